//! Retriever plugins (slot `gluemap_core::pipeline::stages::Retriever`): exhaustive pairs up to N
//! images, a sequential window for video, and above N a VLAD global descriptor learned from the
//! collection's own SIFT descriptors with k nearest neighbours.
