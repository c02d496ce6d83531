//! Small shared utilities: a seeded random number generator, atomic file writes, progress bars,
//! seeded benchmark workloads.

pub mod atomic;
pub mod progress;
pub mod rng;
pub mod workloads;

/// Implements `FromStr` for a unit enum from a table of names: `from_str_by_name!(Type, Error,
/// |s| error_of_an_unknown_name_s, { "name" => Variant, ... })`.
macro_rules! from_str_by_name {
    ($ty:ty, $err:ty, |$s:ident| $unknown:expr, { $($name:literal => $var:ident),+ $(,)? }) => {
        impl std::str::FromStr for $ty {
            type Err = $err;
            fn from_str($s: &str) -> Result<Self, $err> {
                match $s {
                    $($name => Ok(Self::$var),)+
                    _ => Err($unknown),
                }
            }
        }
    };
}
pub(crate) use from_str_by_name;

/// Runs `f` on a fresh pool of `threads` worker threads (the unit tests' check that a result
/// does not depend on the thread count).
#[cfg(test)]
pub(crate) fn on_threads<R: Send>(threads: usize, f: impl FnOnce() -> R + Send) -> R {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("a thread pool")
        .install(f)
}
