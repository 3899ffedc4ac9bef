"""The machine's SGEMM rate with OpenBLAS (numpy) and MKL (torch), on the shapes `examples/sgemm_rate.rs` times
through the `gemm` crate. Run with the reference environment's python (scripts/bench-vs-pytorch.sh sets it up):
    OMP_NUM_THREADS=2 OPENBLAS_NUM_THREADS=2 REF/venv/bin/python scripts/sgemm-rate.py
Prints GFLOP/s (2*m*n*k per product), medians of 9 samples of ~0.2 s each."""
import os, statistics, time

import numpy as np
import torch

threads = int(os.environ.get("OMP_NUM_THREADS", "2"))
torch.set_num_threads(threads)
SHAPES = [
    (2048, 2048, 2048, "large square"),
    (400, 2304, 768, "CLIP qkv, batch 8"),
    (400, 3072, 768, "CLIP MLP up, batch 8"),
    (400, 768, 3072, "CLIP MLP down, batch 8"),
    (512, 128, 128, "render MLP layer, one chunk"),
]


def rate(run, flop):
    run()
    t = time.perf_counter(); run(); once = max(time.perf_counter() - t, 1e-7)
    reps = max(1, min(100000, int(0.2 / once)))
    out = []
    for _ in range(9):
        t = time.perf_counter()
        for _ in range(reps):
            run()
        out.append(flop * reps / (time.perf_counter() - t) / 1e9)
    return statistics.median(out)


print(f"{threads} thread(s); torch {torch.__version__} ({torch.backends.mkl.is_available() and 'MKL' or 'no MKL'}), numpy {np.__version__}")
print("| product (m × n × k) | what | OpenBLAS (numpy) GFLOP/s | torch GFLOP/s |")
print("|---|---|---:|---:|")
for m, n, k, what in SHAPES:
    a = np.random.rand(m, k).astype(np.float32); b = np.random.rand(k, n).astype(np.float32)
    c = np.empty((m, n), np.float32)
    ta, tb = torch.from_numpy(a), torch.from_numpy(b); tc = torch.empty(m, n)
    flop = 2.0 * m * n * k
    r_np = rate(lambda: np.matmul(a, b, out=c), flop)
    r_t = rate(lambda: torch.matmul(ta, tb, out=tc), flop)
    print(f"| {m} × {n} × {k} | {what} | {r_np:.1f} | {r_t:.1f} |")
