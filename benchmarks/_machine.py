"""What the benchmark scripts say about the machine: the CPU model name and a matmul rate."""

from __future__ import annotations

import platform
import time


def cpu_model() -> str:
    """The first ``model name`` of /proc/cpuinfo, else what ``platform`` knows."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def matmul_gflops(rows: int, inner: int, cols: int, repeats: int = 300, device: str = "cpu") -> float:
    """Sustained GFLOP/s of one fp32 product ``(rows, inner) @ (inner, cols)`` repeated on ``device``
    (one thread if the caller set it): the rate a script's compute-bound ceiling divides by."""
    import torch  # here, so that importing this module for cpu_model() does not need torch

    a, b = torch.randn(rows, inner, device=device), torch.randn(inner, cols, device=device)
    for _ in range(20):
        a @ b
    if a.is_cuda:
        torch.cuda.synchronize()
    t0 = time.perf_counter()
    for _ in range(repeats):
        a @ b
    if a.is_cuda:
        torch.cuda.synchronize()
    return 2 * rows * inner * cols * repeats / (time.perf_counter() - t0) / 1e9
