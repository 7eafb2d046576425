//! TODO(skeleton): order stage.
