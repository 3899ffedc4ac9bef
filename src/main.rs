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
///
/// It reads CPUID itself: `is_x86_feature_detected!` answers `true` at compile time for every feature the build
/// enables, which is exactly what must not be assumed here. Integer code and static strings only, so that it
/// runs on the CPUs it refuses (checked under `qemu-x86_64 -cpu Nehalem`, docs/performance.md#portable-builds).
#[cfg(target_arch = "x86_64")]
mod floor {
    use std::arch::x86_64::__cpuid_count;
    use std::io::Write;

    /// Register state a feature needs the OS to save: none, the AVX `ymm` state, or also AVX-512's.
    const GPR: u8 = 0;
    const YMM: u8 = 1;
    const ZMM: u8 = 2;

    /// (name, CPUID leaf, register 0 = EBX / 1 = ECX, bit mask, OS state, whether the build assumes it). Masks,
    /// not bit numbers: a variable shift compiles to BMI2's `shrx` in this build, which the CPUs refused here lack.
    const FEATURES: [(&str, u32, u8, u32, u8, bool); 12] = [
        (
            "sse4.2",
            1,
            1,
            1 << 20,
            GPR,
            cfg!(target_feature = "sse4.2"),
        ),
        ("avx", 1, 1, 1 << 28, YMM, cfg!(target_feature = "avx")),
        ("fma", 1, 1, 1 << 12, YMM, cfg!(target_feature = "fma")),
        ("f16c", 1, 1, 1 << 29, YMM, cfg!(target_feature = "f16c")),
        ("movbe", 1, 1, 1 << 22, GPR, cfg!(target_feature = "movbe")),
        ("avx2", 7, 0, 1 << 5, YMM, cfg!(target_feature = "avx2")),
        ("bmi1", 7, 0, 1 << 3, GPR, cfg!(target_feature = "bmi1")),
        ("bmi2", 7, 0, 1 << 8, GPR, cfg!(target_feature = "bmi2")),
        (
            "avx512f",
            7,
            0,
            1 << 16,
            ZMM,
            cfg!(target_feature = "avx512f"),
        ),
        (
            "avx512dq",
            7,
            0,
            1 << 17,
            ZMM,
            cfg!(target_feature = "avx512dq"),
        ),
        (
            "avx512bw",
            7,
            0,
            1 << 30,
            ZMM,
            cfg!(target_feature = "avx512bw"),
        ),
        (
            "avx512vl",
            7,
            0,
            1 << 31,
            ZMM,
            cfg!(target_feature = "avx512vl"),
        ),
    ];

    #[inline(never)]
    fn has(leaf: u32, reg: u8, mask: u32) -> bool {
        // CPUID exists on every x86-64 CPU (a safe intrinsic); leaves above the maximum are not asked.
        let max = __cpuid_count(leaf & 0x8000_0000, 0).eax;
        if leaf > max {
            return false;
        }
        let r = __cpuid_count(leaf, 0);
        let word = if reg == 0 { r.ebx } else { r.ecx };
        word & mask != 0
    }

    /// Whether the OS saves the registers of `state` (XCR0 bits 1-2, and 5-7 for AVX-512).
    #[inline(never)]
    fn os_saves(state: u8) -> bool {
        if state == GPR {
            return true;
        }
        if !has(1, 1, 1 << 27) {
            return false; // no OSXSAVE: no XGETBV either
        }
        let (lo, _hi): (u32, u32);
        // SAFETY: XGETBV with ECX = 0 is available when CPUID says OSXSAVE.
        unsafe {
            std::arch::asm!("xgetbv", in("ecx") 0u32, out("eax") lo, out("edx") _hi, options(nomem, nostack));
        }
        let mask = if state == YMM { 0b110 } else { 0b1110_0110 };
        lo & mask == mask
    }

    fn usable(leaf: u32, reg: u8, mask: u32, state: u8) -> bool {
        has(leaf, reg, mask) && os_saves(state)
    }

    #[inline(never)]
    pub(super) fn check() {
        let mut missing = false;
        let mut i = 0;
        while i < FEATURES.len() {
            let (_, leaf, reg, mask, state, assumed) = FEATURES[i];
            if assumed && !usable(leaf, reg, mask, state) {
                missing = true;
            }
            i += 1;
        }
        // LZCNT: extended leaf 0x8000_0001, ECX bit 5.
        if cfg!(target_feature = "lzcnt") && !has(0x8000_0001, 1, 1 << 5) {
            missing = true;
        }
        if missing {
            below_floor();
        }
    }

    #[cold]
    #[inline(never)]
    fn below_floor() -> ! {
        let mut err = std::io::stderr().lock();
        let _ = err
            .write_all(b"error: this lernr binary was compiled for CPU features this CPU lacks:");
        let mut i = 0;
        while i < FEATURES.len() {
            let (name, leaf, reg, mask, state, assumed) = FEATURES[i];
            if assumed && !usable(leaf, reg, mask, state) {
                let _ = err.write_all(b" ");
                let _ = err.write_all(name.as_bytes());
            }
            i += 1;
        }
        if cfg!(target_feature = "lzcnt") && !has(0x8000_0001, 1, 1 << 5) {
            let _ = err.write_all(b" lzcnt");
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
