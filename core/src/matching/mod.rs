//! Descriptor matching: nearest neighbours by descriptor dot product (a blocked integer GEMM),
//! mutual check, ratio test and maximum distance with COLMAP's defaults.
