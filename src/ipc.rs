//! TODO(owner): see module map in README.
