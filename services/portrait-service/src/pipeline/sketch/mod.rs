//! TODO(skeleton): sketch backends.
