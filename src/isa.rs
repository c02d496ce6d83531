//! The one place that decides which instruction set the hand-written float kernels run on.
//!
//! The crate is built for the x86-64 baseline (no `-C target-cpu=native`); its kernels are
//! compiled several times (`#[target_feature]`) and one build is picked at run time:
//!
//! | [`Isa`] | needs | direct convolution (`nn::spatial::direct`) | softmax / GELU kernels (`nn::dense::simd`) | float32 attention (`nn::dense::attention`) | hash grid (`nerf::hashgrid`) |
//! |---|---|---|---|---|---|
//! | `avx512` | AVX-512F, AVX2, FMA | AVX-512 intrinsics, fused | AVX-512 build | unfused: faer products + softmax kernels | AVX2 + FMA build |
//! | `avx2` | AVX2, FMA | AVX2 + FMA build, fused | AVX2 + FMA build | fused, AVX2 + FMA micro-kernel (`nn::dense::fused`) | AVX2 + FMA build |
//! | `scalar` | nothing (x86-64 baseline, or any other target) | separate multiply and add | baseline build (software `fma`) | unfused, as `avx512` | exact software `fma` / `floor` |
//!
//! Which results agree across the choices (tested in each module by running every ISA the host
//! has): the softmax / GELU kernels and the hash grid give bit-identical results under every
//! [`Isa`] (their source fixes each rounding); the direct convolution gives bit-identical results
//! under `avx2` and `avx512` and differs from them under `scalar` by float32 rounding only (a
//! multiply and an add are two roundings where the fused forms round once); the float32
//! attention gives the same bits under `scalar` and `avx512` and, fused, differs from them under
//! `avx2` by float32 rounding (another summation order; its portable build gives the AVX2 bits).
//! GEMM is faer's, which picks its own kernels from the CPU and is not governed by this switch.
//!
//! Choice, read once per process: the environment variable `DESCSYNTH_ISA` (`scalar`, `avx2` or
//! `avx512`), else [`Isa::best`] for the host. A value that is not one of those names, or names
//! an instruction set the host lacks, is an [`IsaError`] ([`configured`] returns it; the command
//! line checks it before it runs anything). [`force`] fixes the choice for the process instead
//! (`descsynth bench --isa`), and [`run_with`] runs a closure under a given ISA on a thread pool
//! of its own without touching the process environment (for tests and comparisons).

use std::cell::Cell;
use std::sync::OnceLock;

/// The environment variable that overrides the detected instruction set.
pub const ENV_VAR: &str = "DESCSYNTH_ISA";

/// An instruction-set level of the float kernels (see the module table).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Isa {
    /// The target's baseline: no `#[target_feature]` build.
    Scalar,
    /// x86-64 with AVX2 and FMA.
    Avx2,
    /// x86-64 with AVX-512F (and AVX2, FMA).
    Avx512,
}

/// Every [`Isa`], narrowest first.
pub const ALL: [Isa; 3] = [Isa::Scalar, Isa::Avx2, Isa::Avx512];

/// A bad instruction-set choice.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum IsaError {
    /// A name that is not `scalar`, `avx2` or `avx512`.
    #[error(
        "unknown instruction set {value:?} (from {source_name}): expected scalar, avx2 or avx512"
    )]
    Unknown {
        value: String,
        source_name: &'static str,
    },
    /// An instruction set this CPU does not have.
    #[error("instruction set {isa} (from {source_name}) is not supported by this CPU ({cpu}); supported: {supported}")]
    Unsupported {
        isa: Isa,
        source_name: &'static str,
        cpu: String,
        supported: String,
    },
    /// [`force`] after the process had already fixed another choice.
    #[error(
        "instruction set already fixed to {fixed} for this process; cannot switch to {wanted}"
    )]
    AlreadyFixed { fixed: Isa, wanted: Isa },
    /// A thread pool for [`run_with`] could not be built.
    #[error("cannot build a {threads}-thread pool: {why}")]
    Pool { threads: usize, why: String },
}

impl Isa {
    /// The name used by `DESCSYNTH_ISA` and `--isa`.
    pub fn name(self) -> &'static str {
        match self {
            Isa::Scalar => "scalar",
            Isa::Avx2 => "avx2",
            Isa::Avx512 => "avx512",
        }
    }

    /// Parses a name as [`std::str::FromStr`] does, naming where it came from in the error.
    pub fn parse_from(value: &str, source_name: &'static str) -> Result<Isa, IsaError> {
        match value.trim().to_ascii_lowercase().as_str() {
            "scalar" => Ok(Isa::Scalar),
            "avx2" => Ok(Isa::Avx2),
            "avx512" => Ok(Isa::Avx512),
            _ => Err(IsaError::Unknown {
                value: value.to_string(),
                source_name,
            }),
        }
    }

    /// Whether this CPU runs the kernels of this level (`Scalar` always).
    pub fn is_supported(self) -> bool {
        match self {
            Isa::Scalar => true,
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => {
                std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
            }
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => {
                Isa::Avx2.is_supported() && std::arch::is_x86_feature_detected!("avx512f")
            }
            #[cfg(not(target_arch = "x86_64"))]
            _ => false,
        }
    }

    /// The widest level this CPU supports.
    pub fn best() -> Isa {
        ALL.into_iter()
            .rev()
            .find(|i| i.is_supported())
            .unwrap_or(Isa::Scalar)
    }

    /// `self` if the CPU supports it, else [`IsaError::Unsupported`].
    pub fn check(self, source_name: &'static str) -> Result<Isa, IsaError> {
        if self.is_supported() {
            Ok(self)
        } else {
            Err(IsaError::Unsupported {
                isa: self,
                source_name,
                cpu: cpu_model().unwrap_or_else(|| "unknown CPU".into()),
                supported: supported()
                    .iter()
                    .map(|i| i.name())
                    .collect::<Vec<_>>()
                    .join(", "),
            })
        }
    }
}

impl std::fmt::Display for Isa {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Isa {
    type Err = IsaError;
    fn from_str(s: &str) -> Result<Isa, IsaError> {
        Isa::parse_from(s, "argument")
    }
}

/// Every level this CPU supports, narrowest first (`Scalar` is always there).
pub fn supported() -> Vec<Isa> {
    ALL.into_iter().filter(|i| i.is_supported()).collect()
}

/// The process-wide choice: `Ok` once fixed by [`force`] or read from [`ENV_VAR`].
static PROCESS: OnceLock<Result<Isa, IsaError>> = OnceLock::new();

thread_local! {
    /// The choice of a [`run_with`] pool's threads (none elsewhere).
    static LOCAL: Cell<Option<Isa>> = const { Cell::new(None) };
}

/// The choice from [`ENV_VAR`] (unset or empty: [`Isa::best`]), checked against the CPU.
fn from_env() -> Result<Isa, IsaError> {
    match std::env::var(ENV_VAR) {
        Ok(v) if !v.trim().is_empty() => Isa::parse_from(&v, ENV_VAR)?.check(ENV_VAR),
        Ok(_) | Err(std::env::VarError::NotPresent) => Ok(Isa::best()),
        Err(std::env::VarError::NotUnicode(v)) => Err(IsaError::Unknown {
            value: v.to_string_lossy().into_owned(),
            source_name: ENV_VAR,
        }),
    }
}

/// The process-wide choice ([`force`], else [`ENV_VAR`] read on the first call, else the best
/// the CPU has), or the error that the environment value is.
pub fn configured() -> Result<Isa, IsaError> {
    PROCESS.get_or_init(from_env).clone()
}

/// Fixes the process-wide choice to `isa` (checked against the CPU) before any kernel has read
/// it; calling it again with the same value is fine, with another one an error.
pub fn force(isa: Isa) -> Result<(), IsaError> {
    let isa = isa.check("--isa")?;
    let got = PROCESS.get_or_init(|| Ok(isa));
    match got {
        Ok(fixed) if *fixed == isa => Ok(()),
        Ok(fixed) => Err(IsaError::AlreadyFixed {
            fixed: *fixed,
            wanted: isa,
        }),
        Err(e) => Err(e.clone()),
    }
}

/// The instruction set the kernels run on in this thread: the [`run_with`] choice on its pool's
/// threads, else [`configured`].
///
/// # Panics
/// When `DESCSYNTH_ISA` holds an unknown or unsupported value (the kernels have no error path;
/// call [`configured`] first to get the error as a value, as the command line does).
#[inline]
pub fn current() -> Isa {
    if let Some(i) = LOCAL.with(|c| c.get()) {
        return i;
    }
    match configured() {
        Ok(i) => i,
        Err(e) => panic!("{e}"),
    }
}

/// Runs `f` on a new pool of `threads` rayon threads on which every kernel uses `isa` (also in
/// `f`'s parallel iterators, which run on that pool), without touching the process environment
/// or the choice of other threads. An ISA the CPU lacks is an error and `f` is not run.
pub fn run_with<R: Send>(
    isa: Isa,
    threads: usize,
    f: impl FnOnce() -> R + Send,
) -> Result<R, IsaError> {
    let isa = isa.check("run_with")?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .start_handler(move |_| LOCAL.with(|c| c.set(Some(isa))))
        .build()
        .map_err(|e| IsaError::Pool {
            threads,
            why: e.to_string(),
        })?;
    Ok(pool.install(f))
}

/// The CPU's model name (`model name` of the first processor in `/proc/cpuinfo`; `None` where
/// that file does not exist or has no such line).
pub fn cpu_model() -> Option<String> {
    let text = std::fs::read_to_string("/proc/cpuinfo").ok()?;
    model_name_of(&text)
}

/// The first non-empty `model name` (x86) or `Model` (some arm kernels) value of a cpuinfo text.
fn model_name_of(cpuinfo: &str) -> Option<String> {
    cpuinfo.lines().find_map(|line| {
        let (key, value) = line.split_once(':')?;
        let key = key.trim();
        (key == "model name" || key == "Model")
            .then(|| value.trim().to_string())
            .filter(|v| !v.is_empty())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_unknown_names_are_errors() {
        for i in ALL {
            assert_eq!(i.name().parse::<Isa>(), Ok(i));
            assert_eq!(i.to_string(), i.name());
        }
        assert_eq!(" AVX2 ".parse::<Isa>(), Ok(Isa::Avx2));
        let e = "sse4".parse::<Isa>().unwrap_err();
        assert!(matches!(&e, IsaError::Unknown { value, .. } if value == "sse4"));
        assert!(e.to_string().contains("expected scalar, avx2 or avx512"));
        assert!(Isa::parse_from("avx-512", ENV_VAR)
            .unwrap_err()
            .to_string()
            .contains(ENV_VAR));
    }

    #[test]
    fn support_is_monotone_and_best_is_supported() {
        let s = supported();
        assert_eq!(s[0], Isa::Scalar);
        assert!(Isa::best().is_supported());
        assert_eq!(*s.last().unwrap(), Isa::best());
        // a level implies the ones below it
        for w in ALL.windows(2) {
            assert!(!w[1].is_supported() || w[0].is_supported());
        }
        for i in ALL {
            assert_eq!(i.check("test").is_ok(), i.is_supported());
        }
        if let Some(missing) = ALL.into_iter().find(|i| !i.is_supported()) {
            let e = missing.check("test").unwrap_err();
            assert!(matches!(e, IsaError::Unsupported { isa, .. } if isa == missing));
            assert!(run_with(missing, 1, || ()).is_err());
        }
    }

    #[test]
    fn run_with_sets_the_choice_on_every_pool_thread_only() {
        let outside = current();
        for isa in supported() {
            let seen = run_with(isa, 2, || {
                use rayon::prelude::*;
                let mut v: Vec<Isa> = (0..64).into_par_iter().map(|_| current()).collect();
                v.push(current());
                v
            })
            .unwrap();
            assert!(seen.iter().all(|&i| i == isa), "{isa}: {seen:?}");
        }
        assert_eq!(current(), outside);
    }

    #[test]
    fn cpu_model_is_read_from_cpuinfo_text() {
        let text = "processor\t: 0\nvendor_id\t: GenuineIntel\nmodel name\t: Intel(R) Xeon(R) Processor\nflags\t\t: fpu\n\nprocessor\t: 1\nmodel name\t: other\n";
        assert_eq!(
            model_name_of(text).as_deref(),
            Some("Intel(R) Xeon(R) Processor")
        );
        assert_eq!(model_name_of("processor : 0\n"), None);
        assert_eq!(model_name_of("model name :   \n"), None);
    }
}
