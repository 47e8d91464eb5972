"""Half-precision pilot offsets in memory (issue 10 item 3): the executors read the model's
float16 offsets as they are (no float32 copy) and request exactly the flow of their float32
copy, so the CPU executor, the optimum pass and the GL runtime stay bit-identical to the float
model and to each other."""

from __future__ import annotations

import dataclasses

import numpy as np

from gpu import cpu
from gpu import executor as ex
from gpu.competitors.optimum import OptimumPass
from gpu.cpu import CpuExecutor
from tests.gpu.test_gl_runtime import _curved_case, compare, states_of


def half_case():
    ldi, flow, plan = _curved_case()
    half = dataclasses.replace(flow, weights=flow.weights.astype(np.float16))
    return ldi, half, dataclasses.replace(half, weights=half.weights.astype(np.float32)), plan


def test_the_half_lookup_is_numpys_conversion():
    bits = np.arange(1 << 16, dtype=np.uint32).astype(np.uint16)
    want = bits.view(np.float16).astype(np.float32)
    got = cpu.HALF_TO_FLOAT32
    assert got.dtype == np.float32
    assert np.array_equal(got.view(np.uint32), want.view(np.uint32))  # NaN payloads included


def test_prepare_keeps_half_offsets_without_a_copy_of_float32():
    ldi, half, _, _ = half_case()
    scene = ex.prepare(ldi, half)
    assert scene.weights.dtype == np.float16
    assert cpu.offsets_for_kernels(scene.weights).dtype == np.uint16
    assert np.shares_memory(cpu.offsets_for_kernels(scene.weights), scene.weights)


def test_half_model_replays_as_its_float32_copy_bit_for_bit():
    ldi, half, full, plan = half_case()
    runs = []
    for model in (half, full):
        executor, states = states_of(CpuExecutor)
        out = executor.replay(ldi, model, plan)
        runs.append((out, states))
    (out_h, st_h), (out_f, st_f) = runs
    assert len(st_h) == len(st_f) == plan.n_samples
    for a, b in zip(st_h, st_f):
        for key in ("nnf", "depth", "flow", "mag", "rgb", "pick_src"):
            assert np.array_equal(a[key], b[key]), key
    for name in out_f:
        assert np.array_equal(out_h[name], out_f[name])
    opt_h, opt_f = (OptimumPass().replay(ldi, m, plan) for m in (half, full))
    for name in opt_f:
        assert np.array_equal(opt_h[name], opt_f[name])


def test_half_model_gl_matches_the_cpu(gl_ctx):
    ldi, half, _, plan = half_case()
    compare(gl_ctx, ldi, half, plan)
