//! TODO(skeleton): strokes stage.
