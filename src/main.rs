//! The `lernr` command-line tool.

mod cli;

fn main() -> std::process::ExitCode {
    // First, before any code compiled for the build's floor runs: a CPU below it would die of an illegal
    // instruction somewhere later, with no word of why.
    #[cfg(target_arch = "x86_64")]
    floor::check();
    cli::main()
}

/// The start-up check of the CPU against the features the binary was compiled for (`lernr::core::cpu`).
/// Integer code only (feature tests and static strings), so that it runs on the CPUs it refuses.
#[cfg(target_arch = "x86_64")]
mod floor {
    use std::io::Write;

    /// Each feature the build assumes, and whether this CPU has it.
    macro_rules! compiled_features {
        ($($name:tt),*) => {
            [$((
                $name,
                !cfg!(target_feature = $name) || std::arch::is_x86_feature_detected!($name),
            )),*]
        };
    }

    #[inline(never)]
    pub(super) fn check() {
        let features = compiled_features!(
            "sse4.2", "avx", "avx2", "fma", "f16c", "bmi1", "bmi2", "lzcnt", "movbe", "avx512f",
            "avx512bw", "avx512dq", "avx512vl"
        );
        if features.iter().all(|(_, present)| *present) {
            return;
        }
        below_floor(&features);
    }

    #[cold]
    #[inline(never)]
    fn below_floor(features: &[(&str, bool)]) -> ! {
        let mut err = std::io::stderr().lock();
        let _ = err
            .write_all(b"error: this lernr binary was compiled for CPU features this CPU lacks:");
        for (name, present) in features {
            if !*present {
                let _ = err.write_all(b" ");
                let _ = err.write_all(name.as_bytes());
            }
        }
        let _ = err.write_all(
            b".\nlernr's own build targets x86-64-v3 (AVX2, FMA, F16C, BMI1/2, LZCNT, MOVBE; .cargo/config.toml). \
              Rebuild for this CPU: RUSTFLAGS=\"-C target-cpu=x86-64\" cargo build --release \
              (every network keeps full speed through run-time dispatch; only the local LLM of `lernr ask` \
              runs ~2x slower).\n",
        );
        std::process::exit(3)
    }
}
