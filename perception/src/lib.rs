//! placeholder, replaced by the crate's issue
