//! Where and how tensor work runs: the backend a run computes on, the thread pools, subnormal
//! flushing, the allocator's cache and the shared device generator. Depends on nothing else
//! in the crate.

pub mod allocator;
pub mod denormals;
pub mod device_rng;
pub mod devices;
pub mod threads;
