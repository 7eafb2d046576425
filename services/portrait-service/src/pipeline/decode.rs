//! TODO(skeleton): decode stage.
