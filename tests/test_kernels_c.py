"""The supervisor's period kernels as C files (energympc.supervisor.kernels_c): the files the
export ships and ems_controller.c calls compute what StepKernels' compiled calls compute, bit
for bit, on seeded random inputs; their sizes are the functions'."""

import shutil

import numpy as np
import pytest

from energympc.solvers import library
from energympc.solvers.fastcall import FLAGS, FastFunction
from energympc.supervisor.kernels import RING, post_function, pre_function
from energympc.supervisor.kernels_c import kernel_files, per_piece

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
PIECES, NODES = 2, 26


@pytest.fixture(scope="module")
def files():
    return kernel_files(PIECES, NODES)


def _pair(f, files, key):
    """(FastFunction of f on its own library, the same on the exported file's library)."""
    so = library.build_linked([({f"ems_kernel_{key}.c": files[f"ems_kernel_{key}.c"]}, FLAGS)],
                              f"test_kernel_{key}", "the kernel")  # fmt: skip
    own, shipped = FastFunction(f, compiled=True), FastFunction(f, compiled=True)
    assert own.compiled
    shipped._load(str(so))  # the generated API of the shipped file (work sizes, entry point)
    shipped.call = shipped._call_c
    return own, shipped


def _fill(fcs, rng, fix=None):
    for name in fcs[0].arg:
        a = fcs[0].arg[name]
        a[...] = rng.uniform(-1.0, 1.0, a.shape)
        if fix and name in fix:
            a[...] = fix[name](a.shape)
        for other in fcs[1:]:
            other.arg[name][...] = a


def test_pre_kernel_file_is_the_compiled_call(files):
    fcs = _pair(pre_function(RING, PIECES), files, "pre")
    rng = np.random.default_rng(7)
    for _ in range(20):
        t0 = rng.uniform(0.0, 5.0)
        ring_t = np.append(np.sort(t0 + rng.uniform(-0.05, 0.05, RING)), rng.integers(0, RING))
        _fill(fcs, rng, {"ring_t": lambda s, r=ring_t: r, "h": lambda s: 0.02,
                         "times": lambda s, t=t0: [t, t + 0.028, t + 0.02],
                         "DT_check": lambda s: rng.uniform(0.0, 0.004, s)})  # fmt: skip
        for fc in fcs:
            fc.call()
        for name in fcs[0].res:
            assert np.array_equal(fcs[0].res[name], fcs[1].res[name], equal_nan=True), name


def test_post_kernel_file_is_the_compiled_call(files):
    fcs = _pair(post_function(2, NODES), files, "post")
    rng = np.random.default_rng(8)
    for _ in range(20):
        _fill(fcs, rng, {"horizon": lambda s: 1.0, "land": lambda s: [1.0, 0.15, 0.3],
                         "de": lambda s: 0.6})  # fmt: skip
        for fc in fcs:
            fc.call()
        for name in fcs[0].res:
            assert np.array_equal(fcs[0].res[name], fcs[1].res[name], equal_nan=True), name


def test_dims_header_sizes(files):
    h = files["energympc_kernels_dims.h"]
    pre, post = pre_function(RING, PIECES), post_function(2, NODES)
    assert f"#define EMS_KERN_PRE {pre.name()}" in h and f"#define EMS_KERN_POST {post.name()}" in h
    assert f"#define EMS_KERN_SZ_W {max(pre.sz_w(), post.sz_w())}" in h
    assert f"#define EMS_KERN_NODES {NODES}" in h
    assert per_piece(0.028, 0.02) == 2 and per_piece(0.02, 0.02) == 1
