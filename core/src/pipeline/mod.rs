//! Stage traits, config schema and the controller.
