//! The one SIMD dispatch point, and the weight-streaming panels of short texts.

#[allow(unused_imports)]
use super::*;

/// Which SIMD lernr's hand-written kernels use (here and in [`crate::models::efficientnet_lite`]): the one
/// dispatch point, detected once at run time whatever the binary was compiled for (the GEMMs of the `gemm`
/// crate dispatch on their own). [`multiversion!`] compiles a plain loop for each level.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Simd {
    /// AVX-512F with FMA (the kernels compiled for it use both).
    Avx512,
    /// AVX2 with FMA.
    Avx2Fma,
    /// Plain x86-64 (SSE2) or another architecture.
    Baseline,
}

impl Simd {
    /// The widest level whose every feature `cpu` has: the AVX-512 kernels are compiled with
    /// `avx512f,avx2,fma` and the AVX2 ones with `avx2,fma` (a CPU or hypervisor may expose AVX-512F without FMA,
    /// or AVX2 without FMA; then the next level down runs).
    pub(crate) fn select(cpu: &crate::core::cpu::CpuFeatures) -> Simd {
        if cfg!(target_arch = "x86_64") {
            if cpu.avx512f && cpu.avx2 && cpu.avx && cpu.fma {
                return Simd::Avx512;
            }
            if cpu.avx2 && cpu.avx && cpu.fma {
                return Simd::Avx2Fma;
            }
        }
        Simd::Baseline
    }
}

/// The [`Simd`] level of this CPU, detected on first use; `LERNR_SIMD=baseline|avx2|avx512` caps it (to
/// compare the paths; a level the CPU lacks is never picked).
pub(crate) fn simd() -> Simd {
    #[cfg(test)]
    match FORCED.load(std::sync::atomic::Ordering::SeqCst) {
        1 => return Simd::Baseline,
        2 => return Simd::Avx2Fma,
        3 => return Simd::Avx512,
        _ => {}
    }
    use std::sync::OnceLock;
    static LEVEL: OnceLock<Simd> = OnceLock::new();
    *LEVEL.get_or_init(|| {
        let best = Simd::select(&crate::core::cpu::CpuFeatures::detect());
        let cap = match std::env::var("LERNR_SIMD").as_deref() {
            Ok("baseline") => Simd::Baseline,
            Ok("avx2") => Simd::Avx2Fma,
            _ => Simd::Avx512,
        };
        let rank = |s: Simd| match s {
            Simd::Baseline => 0,
            Simd::Avx2Fma => 1,
            Simd::Avx512 => 2,
        };
        if rank(cap) < rank(best) {
            cap
        } else {
            best
        }
    })
}

/// Tests run the kernels at a chosen level ([`with_simd`]): 0 none, else 1 + the level. Process-wide (the
/// kernels run on rayon's threads), so other tests running meanwhile may get that level too: every level
/// gives the same numbers, or the same to rounding.
#[cfg(test)]
static FORCED: std::sync::atomic::AtomicU8 = std::sync::atomic::AtomicU8::new(0);

/// Runs `f` with [`simd`] answering `level` (tests only; never a level the CPU lacks).
#[cfg(test)]
pub(crate) fn with_simd<R>(level: Simd, f: impl FnOnce() -> R) -> R {
    static ONE: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _one = ONE.lock().unwrap_or_else(|e| e.into_inner());
    let code = match level {
        Simd::Baseline => 1,
        Simd::Avx2Fma => 2,
        Simd::Avx512 => 3,
    };
    FORCED.store(code, std::sync::atomic::Ordering::SeqCst);
    let r = f();
    FORCED.store(0, std::sync::atomic::Ordering::SeqCst);
    r
}

/// Compiles `fn $name($args) $body` three times — for AVX-512F (+ AVX2, FMA), for AVX2 + FMA and for the
/// baseline — and calls the widest one [`simd`] allows: auto-vectorised loops get the CPU's vector width at run
/// time in a binary built for any floor. The body must be plain Rust (no explicit FMA), so that every version
/// gives the same numbers (Rust never contracts `a * b + c` on its own).
macro_rules! multiversion {
    ($(#[$meta:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)? $body:block) => {
        $(#[$meta])*
        $vis fn $name($($arg: $ty),*) $(-> $ret)? {
            #[inline(always)]
            fn body($($arg: $ty),*) $(-> $ret)? $body
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx512f,avx2,fma")]
            unsafe fn avx512($($arg: $ty),*) $(-> $ret)? { body($($arg),*) }
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx2,fma")]
            unsafe fn avx2($($arg: $ty),*) $(-> $ret)? { body($($arg),*) }
            match $crate::kernels::simd() {
                #[cfg(target_arch = "x86_64")]
                // SAFETY: `simd()` picks a level only when the CPU has every feature it enables.
                $crate::kernels::Simd::Avx512 => unsafe { avx512($($arg),*) },
                #[cfg(target_arch = "x86_64")]
                // SAFETY: as above.
                $crate::kernels::Simd::Avx2Fma => unsafe { avx2($($arg),*) },
                _ => body($($arg),*),
            }
        }
    };
}
pub(crate) use multiversion;

/// Columns per weight panel of [`few_rows_matmul`]: a tile of 4 rows × 32 columns is 16 eight-lane accumulators
/// (LLVM keeps 256-bit vectors on these CPUs), all in registers.
pub(crate) const PANEL_COLUMNS: usize = 32;

/// In-major weights `w` (`[k, n]` row-major) as column panels for [`few_rows_matmul`]: panel `p` holds columns
/// `32 p .. 32 p + 32` as a contiguous `[k, 32]` block (the last one zero-padded), so a panel is streamed front to
/// back instead of 128 bytes per `n`-wide row.
pub(crate) fn pack_column_panels(w: &[f32], k: usize, n: usize) -> Vec<f32> {
    assert_eq!(w.len(), k * n, "pack_column_panels: weights are not [k, n]");
    let panels = n.div_ceil(PANEL_COLUMNS);
    let mut out = vec![0f32; panels * k * PANEL_COLUMNS];
    for (p, panel) in out.chunks_mut(k * PANEL_COLUMNS).enumerate() {
        let (o0, width) = (p * PANEL_COLUMNS, PANEL_COLUMNS.min(n - p * PANEL_COLUMNS));
        for c in 0..k {
            panel[c * PANEL_COLUMNS..c * PANEL_COLUMNS + width]
                .copy_from_slice(&w[c * n + o0..c * n + o0 + width]);
        }
    }
    out
}

/// `out = xs · panel` for the rows `xs` (`[m, k]` row-major) and one weight panel of [`pack_column_panels`]
/// (`[k, 32]`): `out` is `[m, 32]` row-major (padded columns come out 0). Weight-streaming: each panel row is
/// loaded once for up to four input rows, every output lane its own accumulator (no horizontal sums, no dependency
/// chain per output). Meant for the few rows of a short text.
pub(crate) fn few_rows_matmul(xs: &[f32], k: usize, panel: &[f32], out: &mut [f32]) {
    let m = xs.len() / k.max(1);
    assert!(
        xs.len() == m * k && panel.len() == k * PANEL_COLUMNS && out.len() == m * PANEL_COLUMNS,
        "few_rows_matmul: shapes do not match"
    );
    match simd() {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the CPU supports the features, checked by `simd()`.
        Simd::Avx512 => unsafe { few_rows_avx512(xs, m, k, panel, out) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above.
        Simd::Avx2Fma => unsafe { few_rows_avx2(xs, m, k, panel, out) },
        _ => few_rows_body(xs, m, k, panel, out, false),
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2,fma")]
unsafe fn few_rows_avx512(xs: &[f32], m: usize, k: usize, panel: &[f32], out: &mut [f32]) {
    few_rows_body(xs, m, k, panel, out, true)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn few_rows_avx2(xs: &[f32], m: usize, k: usize, panel: &[f32], out: &mut [f32]) {
    few_rows_body(xs, m, k, panel, out, true)
}

/// Row groups of 4 (then the rest).
#[inline(always)]
pub(super) fn few_rows_body(
    xs: &[f32],
    m: usize,
    k: usize,
    panel: &[f32],
    out: &mut [f32],
    fused: bool,
) {
    for r0 in (0..m).step_by(4) {
        let rows = (m - r0).min(4);
        let x = &xs[r0 * k..(r0 + rows) * k];
        let dst = &mut out[r0 * PANEL_COLUMNS..(r0 + rows) * PANEL_COLUMNS];
        match rows {
            4 => few_rows_tile::<4>(x, k, panel, dst, fused),
            3 => few_rows_tile::<3>(x, k, panel, dst, fused),
            2 => few_rows_tile::<2>(x, k, panel, dst, fused),
            _ => few_rows_tile::<1>(x, k, panel, dst, fused),
        }
    }
}

/// One `R × 32` tile: `dst[r] = x_r · panel`.
#[inline(always)]
pub(super) fn few_rows_tile<const R: usize>(
    x: &[f32],
    k: usize,
    panel: &[f32],
    dst: &mut [f32],
    fused: bool,
) {
    let mut acc = [[0f32; PANEL_COLUMNS]; R];
    for (c, wc) in panel.chunks_exact(PANEL_COLUMNS).enumerate().take(k) {
        for (r, a) in acc.iter_mut().enumerate() {
            let xv = x[r * k + c];
            for l in 0..PANEL_COLUMNS {
                a[l] = if fused {
                    xv.mul_add(wc[l], a[l])
                } else {
                    a[l] + xv * wc[l]
                };
            }
        }
    }
    for (a, d) in acc.iter().zip(dst.chunks_exact_mut(PANEL_COLUMNS)) {
        d.copy_from_slice(a);
    }
}
