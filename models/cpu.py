"""CPU and memory settings for inference, and a description of the CPU for the benchmarks' figures.

`keep_freed_memory()`: glibc's malloc serves each buffer above its mmap threshold (128 KiB at
first) with a fresh mmap and unmaps it on free, and trims the heap top above its trim threshold;
the 64-agent batch allocates ~1 MB activations, so every call faulted ~300-500 fresh pages in
again (measured: 1.0 of 3.2 ms per call in the kernel on a 2-core AMD EPYC VM, more on hosts
where a page fault costs more). Fixed thresholds keep the freed buffers in the heap for reuse.
"""
from __future__ import annotations

import ctypes
import platform
from pathlib import Path

_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc's malloc.h
_MMAP_THRESHOLD = 32 << 20  # glibc's largest allowed value on 64-bit
_TRIM_THRESHOLD = 128 << 20
_done: bool | None = None


def keep_freed_memory() -> bool:
    """Set glibc's malloc thresholds once per process (see the module doc); False where the C
    library is not glibc (nothing changed)."""
    global _done
    if _done is None:
        try:
            libc = ctypes.CDLL(None)
            _done = bool(libc.mallopt(_M_MMAP_THRESHOLD, _MMAP_THRESHOLD)) and bool(
                libc.mallopt(_M_TRIM_THRESHOLD, _TRIM_THRESHOLD))
        except (OSError, AttributeError):
            _done = False
    return _done


def freeze_start_up() -> int:
    """Exempt everything alive now from Python's cyclic GC (gc.freeze), once a tick loop's process
    has started up: call it after the model, the nodes and the agents are built, before the loop.

    A collection of the oldest generation scans every tracked object; after torch, the model and
    64 agents that is ~200,000, and one such collection took 64 ms in the middle of a tick (`pico
    bench ros --protocol`, timed with gc.callbacks on an AVX-512 EPYC): the agents' tick p99 was
    39-69 ms against a p50 of 11-16 ms, and about 15 ms with the start-up frozen. What later ticks
    allocate is collected as before. Returns the number of objects frozen."""
    import gc

    gc.collect()  # (what start-up left as garbage goes now, not into the frozen generation)
    gc.freeze()
    return gc.get_freeze_count()


def cpu_model() -> str:
    """This machine's CPU as `describe_cpu` gives it. The speed targets hold "on every machine of
    our kind", and one EPYC VM measured a third of another's speed, so every benchmark prints
    this with its figures."""
    import os

    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        text = ""
    return describe_cpu(text, os.cpu_count() or 1)


def describe_cpu(cpuinfo: str, count: int) -> str:
    """/proc/cpuinfo's text -> 'AMD EPYC (family 25 model 1, AVX2), 2 CPUs' or similar: the model
    name the kernel reports (a hypervisor may shorten it), its family and model numbers, its widest
    vector ISA (AVX-512 or AVX2; torch picks its kernels by it) and the CPU count."""
    info: dict[str, str] = {}
    for line in cpuinfo.splitlines():
        key, _, value = line.partition(":")
        info.setdefault(key.strip(), value.strip())
    name = info.get("model name") or platform.processor() or platform.machine()
    flags = info.get("flags", "").split()
    isa = ["AVX-512"] if "avx512f" in flags else ["AVX2"] if "avx2" in flags else []
    fam = [f"family {info['cpu family']} model {info['model']}"] if "cpu family" in info and "model" in info else []
    detail = ", ".join(fam + isa)
    return f"{name}{f' ({detail})' if detail else ''}, {count} CPUs"


def torch_cpu() -> str:
    """Which kernels torch uses here: its vector ISA, its BLAS, and the threads it runs."""
    import torch

    cfg = torch.__config__.show()
    blas = next((p.split("=", 1)[1] for p in cfg.replace(",", " ").split() if p.startswith("BLAS_INFO=")), "?")
    return (f"torch {torch.__version__.split('+')[0]} {torch.backends.cpu.get_cpu_capability()}, BLAS {blas}, "
            f"oneDNN {'on' if torch.backends.mkldnn.is_available() else 'off'}, {torch.get_num_threads()} "
            f"intra-op / {torch.get_num_interop_threads()} inter-op threads")
