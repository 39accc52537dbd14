//! Projection and unprojection for every camera model, with analytic Jacobians.
//! (Implemented in the camera-models work package.)
