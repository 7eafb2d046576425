//! TODO(skeleton): canvas stage.
