//! TODO(skeleton): face stage.
