//! COLMAP sparse models (implemented in the model-IO work package).
