"""models.cpu: the malloc setting that keeps the batched model from faulting pages in each call."""
import gc
import platform
import resource
import weakref

import pytest
import torch

from models.cpu import cpu_model, describe_cpu, freeze_start_up, keep_freed_memory, torch_cpu
from models.network import PicoNet


def test_cpu_description():
    assert cpu_model().endswith(" CPUs") and "threads" in torch_cpu()


def test_the_cpu_kind_printed_with_the_figures():
    """The two EPYC kinds this project measured on, told apart by family, model and vector ISA
    (only the first line of each key counts, as /proc/cpuinfo repeats them per CPU)."""
    zen = ("processor\t: 0\nmodel name\t: AMD EPYC\ncpu family\t: 26\nmodel\t\t: 2\n"
           "flags\t\t: fpu sse2 avx avx2 avx512f avx512bw\nprocessor\t: 1\nmodel name\t: other\n")
    assert describe_cpu(zen, 2) == "AMD EPYC (family 26 model 2, AVX-512), 2 CPUs"
    older = "model name\t: AMD EPYC\ncpu family\t: 23\nmodel\t\t: 49\nflags\t\t: fpu avx avx2\n"
    assert describe_cpu(older, 2) == "AMD EPYC (family 23 model 49, AVX2), 2 CPUs"
    assert describe_cpu("model name\t: Some CPU\n", 4) == "Some CPU, 4 CPUs"


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="glibc's mallopt")
def test_batched_calls_stop_faulting_pages_in():
    """Without the setting every 64-agent call faulted ~300-500 pages in (its ~1 MB activations
    were mmapped and unmapped each call); with it, after the first calls, almost none."""
    assert keep_freed_memory() and keep_freed_memory()  # (idempotent)
    net = PicoNet().eval()
    obs, goal, h = torch.zeros(64, 4, 11, 11), torch.zeros(64, 3), torch.zeros(64, net.hidden_size)
    with torch.inference_mode():
        for _ in range(5):
            net.encode(obs, goal, h, h)
        before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        for _ in range(20):
            net.encode(obs, goal, h, h)
        faults = (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / 20
    assert faults < 20


def test_start_up_objects_leave_the_collections():
    """freeze_start_up: what is alive then is no longer scanned by the GC's collections (the
    agents' tick p99 came from full collections rescanning the start-up, docs/speed.md); garbage
    of start-up is collected first, and what is made later is collected as before."""
    class Node:
        pass

    kept = [Node() for _ in range(500)]
    looped = Node()
    looped.me = looped  # start-up garbage: a reference cycle nothing else holds
    gone = weakref.ref(looped)
    del looped
    try:
        frozen = freeze_start_up()
        assert frozen >= 500 and gc.get_freeze_count() == frozen
        assert gone() is None  # collected, not frozen
        assert not any(o is kept[0] for o in gc.get_objects())  # (in the permanent generation)
        later = Node()
        assert any(o is later for o in gc.get_objects())
    finally:
        gc.unfreeze()
    assert any(o is kept[0] for o in gc.get_objects())


@pytest.mark.parametrize("given, want", [(None, "PASSIVE"), ("ACTIVE", "ACTIVE")])
def test_importing_the_model_sets_openmp_waiting_before_torch_loads(given, want):
    """Any process that gets torch through `models` (the CLI, the agent hosts, scripts) has
    OpenMP's threads sleep, not spin, while they wait; a user's own setting stays."""
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    if given:
        env["OMP_WAIT_POLICY"] = given
    code = ("import sys, os; import pico_ros.agent_host; "
            "print(os.environ.get('OMP_WAIT_POLICY'), 'torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout
    assert out.split() == [want, "True"]
