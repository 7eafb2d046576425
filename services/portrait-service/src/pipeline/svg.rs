//! TODO(skeleton): svg stage.
