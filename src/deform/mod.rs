//! TODO(layer owner): see src/lib.rs for this layer's rule.
