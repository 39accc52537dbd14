//! COLMAP database (implemented in the database work package).
