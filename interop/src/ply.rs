//! PLY export (implemented in the model-IO work package).
