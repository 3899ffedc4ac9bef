//! The CPU lernr runs on: its SIMD features (detected at run time), its model name, and the features this
//! binary was compiled to assume.
//!
//! lernr's own hot loops and the `gemm` crate's kernels pick their SIMD at run time
//! (`crate::kernels`' dispatch), so one binary runs at full speed on every CPU of its architecture. One
//! dependency cannot: candle's quantized kernels (the local LLM of `lernr ask`) choose theirs when compiled.
//! lernr's own build (`.cargo/config.toml`) therefore compiles for the floor [`BUILD_FLOOR`]
//! (x86-64-v3: AVX2, FMA, F16C, BMI1/2, LZCNT, MOVBE); the `lernr` binary checks at start-up, by CPUID, that a
//! CPU has what it was compiled for (`is_x86_feature_detected!`, used here, answers `true` at compile time for
//! every feature the build enables, so [`CpuFeatures::detect`] reports at least the compiled features).

/// The x86-64 floor lernr's own build compiles for (`.cargo/config.toml`), and what it needs of the CPU.
pub const BUILD_FLOOR: &str = "x86-64-v3 (AVX2, FMA, F16C, BMI1, BMI2, LZCNT, MOVBE)";

/// The SIMD-related features of a CPU (all `false` off x86-64).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CpuFeatures {
    pub sse4_2: bool,
    pub avx: bool,
    pub avx2: bool,
    pub fma: bool,
    pub f16c: bool,
    pub bmi1: bool,
    pub bmi2: bool,
    pub lzcnt: bool,
    pub movbe: bool,
    pub avx512f: bool,
    pub avx512bw: bool,
    pub avx512dq: bool,
    pub avx512vl: bool,
}

impl CpuFeatures {
    /// This CPU's features (detected once, at first use).
    pub fn detect() -> CpuFeatures {
        use std::sync::OnceLock;
        static DETECTED: OnceLock<CpuFeatures> = OnceLock::new();
        *DETECTED.get_or_init(|| {
            #[cfg(target_arch = "x86_64")]
            {
                use std::arch::is_x86_feature_detected as has;
                CpuFeatures {
                    sse4_2: has!("sse4.2"),
                    avx: has!("avx"),
                    avx2: has!("avx2"),
                    fma: has!("fma"),
                    f16c: has!("f16c"),
                    bmi1: has!("bmi1"),
                    bmi2: has!("bmi2"),
                    lzcnt: has!("lzcnt"),
                    movbe: has!("movbe"),
                    avx512f: has!("avx512f"),
                    avx512bw: has!("avx512bw"),
                    avx512dq: has!("avx512dq"),
                    avx512vl: has!("avx512vl"),
                }
            }
            #[cfg(not(target_arch = "x86_64"))]
            CpuFeatures::default()
        })
    }

    /// The features this binary was compiled to assume (`-C target-cpu` / `target-feature`).
    pub fn compiled() -> CpuFeatures {
        CpuFeatures {
            sse4_2: cfg!(target_feature = "sse4.2"),
            avx: cfg!(target_feature = "avx"),
            avx2: cfg!(target_feature = "avx2"),
            fma: cfg!(target_feature = "fma"),
            f16c: cfg!(target_feature = "f16c"),
            bmi1: cfg!(target_feature = "bmi1"),
            bmi2: cfg!(target_feature = "bmi2"),
            lzcnt: cfg!(target_feature = "lzcnt"),
            movbe: cfg!(target_feature = "movbe"),
            avx512f: cfg!(target_feature = "avx512f"),
            avx512bw: cfg!(target_feature = "avx512bw"),
            avx512dq: cfg!(target_feature = "avx512dq"),
            avx512vl: cfg!(target_feature = "avx512vl"),
        }
    }

    fn flags(&self) -> [(&'static str, bool); 13] {
        [
            ("sse4.2", self.sse4_2),
            ("avx", self.avx),
            ("avx2", self.avx2),
            ("fma", self.fma),
            ("f16c", self.f16c),
            ("bmi1", self.bmi1),
            ("bmi2", self.bmi2),
            ("lzcnt", self.lzcnt),
            ("movbe", self.movbe),
            ("avx512f", self.avx512f),
            ("avx512bw", self.avx512bw),
            ("avx512dq", self.avx512dq),
            ("avx512vl", self.avx512vl),
        ]
    }

    /// The names of the features present, in a fixed order.
    pub fn names(&self) -> Vec<&'static str> {
        self.flags()
            .into_iter()
            .filter(|(_, on)| *on)
            .map(|(n, _)| n)
            .collect()
    }

    /// Whether the CPU meets x86-64-v3 ([`BUILD_FLOOR`]).
    pub fn meets_v3(&self) -> bool {
        self.avx
            && self.avx2
            && self.fma
            && self.f16c
            && self.bmi1
            && self.bmi2
            && self.lzcnt
            && self.movbe
    }
}

/// The CPU's model name (`/proc/cpuinfo`), when the system says.
pub fn model_name() -> Option<String> {
    let info = std::fs::read_to_string("/proc/cpuinfo").ok()?;
    info.lines()
        .find(|l| l.starts_with("model name"))
        .and_then(|l| l.split_once(':'))
        .map(|(_, v)| v.trim().to_string())
}

/// One line for speed reports: model name, the vector features that matter (AVX2, FMA, AVX-512F) and
/// whether the binary was compiled for more than the baseline.
pub fn describe() -> String {
    let f = CpuFeatures::detect();
    let simd = if f.avx512f && f.fma {
        "AVX-512F + FMA"
    } else if f.avx2 && f.fma {
        "AVX2 + FMA, no AVX-512"
    } else if f.avx {
        "AVX, no AVX2"
    } else {
        "no AVX"
    };
    let compiled = CpuFeatures::compiled();
    let built = if compiled.avx512f {
        "binary built with AVX-512"
    } else if compiled.meets_v3() {
        "binary built for x86-64-v3"
    } else {
        "binary built for the x86-64 baseline"
    };
    format!(
        "{} — {simd}; {built}",
        model_name().unwrap_or_else(|| std::env::consts::ARCH.to_string())
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_and_floor() {
        let v3 = CpuFeatures {
            sse4_2: true,
            avx: true,
            avx2: true,
            fma: true,
            f16c: true,
            bmi1: true,
            bmi2: true,
            lzcnt: true,
            movbe: true,
            ..CpuFeatures::default()
        };
        assert!(v3.meets_v3());
        let old = CpuFeatures {
            avx2: false,
            fma: false,
            ..v3
        };
        assert!(!old.meets_v3());
        assert_eq!(
            old.names(),
            ["sse4.2", "avx", "f16c", "bmi1", "bmi2", "lzcnt", "movbe"]
        );
    }
}
