"""Precision of generation: a sampling choice, not part of a model (no config key).

* ``f32``: every matrix product in float32, as the model was trained.
* ``bf16``: the audio encoder's first layer (``audio_dim`` -> ``encoder_sizes[0]``, over
  all the frames of a chunk at once: generation's one large matrix product, 95% of the
  bundled model's encoder work) takes bfloat16 inputs and accumulates in float32
  (``preferred_element_type``); every other product, the recurrence and its carry stay
  float32. The parameters stay float32 in the checkpoint; the kernel is cast inside the
  compiled program, once per chunk.

  Why only that layer: rounding to bf16 is a step function. A product's last f32 bits
  depend on its shape (a matrix-vector product for one frame, a matrix product for a
  chunk, one song or a batch of them), and now and then such a difference moves a value
  across a bf16 rounding boundary, which changes the next product's input by a whole bf16
  step (2^-8 of it), some 30,000 f32 steps; in the recurrence the change
  then feeds back. With every product in bf16 the bundled model's live frames differed
  from ``sample.py``'s by 1.1e-3 (one frame per call against a chunk) on a CPU with
  native bf16. The first layer's input is the normalised audio, computed element by
  element, the same bits in every shape; its output stays float32: streaming against
  offline then differs by at most 2.3e-6 on the tests' clips (f32: 1.8e-6), one song
  alone against a batch by 4.2e-7 (BENCHMARKS.md, "Precision per path").
* ``auto`` (the default everywhere a dance is made): per path, from figures measured on a
  CPU with native bf16 (BENCHMARKS.md):

  - ``path="batch"`` (``sample.py``, ``generate``: chunks of frames per compiled call):
    ``bf16`` where the hardware multiplies bf16 natively (AMX-BF16 or AVX512-BF16 on
    x86; bf16 tensor cores on a GPU of compute capability 8.0 or newer; any TPU), where
    the large product runs faster; ``f32`` elsewhere, where bf16 is emulated and only
    slower;
  - ``path="live"`` (the :class:`dancejax.Dancer`, one frame per compiled call): ``f32``
    on every device. A one-frame product is a matrix-vector product, which bf16 matrix
    units do not speed up; XLA:CPU computes it in f32 after converting the weights on
    every call, so a bf16 live frame took 1.4 to 1.6 times an f32 one's time.

  The environment variable ``DANCEJAX_PRECISION`` (``f32``, ``bf16`` or ``auto``) decides
  what ``auto`` means for every path and process: the test suite runs under each
  (``.ci/run``). A precision asked for by name is never overridden. :func:`resolve` says
  which and why (``sample.py --debug`` and ``python -m dancejax live --debug`` print it).

The same song gives the same dance to float rounding whatever it is chunked or batched
with, in either precision; across machines the bits differ (their kernels sum in other
orders), so does the precision ``auto`` picks.
"""

from __future__ import annotations

import os
from typing import Any

PRECISIONS = ("auto", "f32", "bf16")
PATHS = ("batch", "live")
ENV = "DANCEJAX_PRECISION"

__all__ = ["ENV", "PATHS", "PRECISIONS", "cpu_flags_here", "forced", "graphdef_for", "native_bf16",
           "resolve"]


def cpu_flags_here() -> frozenset[str]:
    """The x86 feature flags of this machine's first CPU (Linux ``/proc/cpuinfo``)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                if line.startswith("flags"):
                    return frozenset(line.split(":", 1)[1].split())
    except OSError:
        pass
    return frozenset()


def native_bf16(platform: str | None = None, *, cpu_flags: frozenset[str] | None = None,
                compute_capability: str | None = None) -> str | None:
    """Why the default device multiplies bf16 natively (e.g. ``"AMX-BF16"``), or None.

    The arguments override what is detected (for tests): ``platform`` ("cpu", "gpu",
    "tpu"; default the first JAX device's), ``cpu_flags`` (default ``/proc/cpuinfo``'s),
    ``compute_capability`` of a GPU ("8.0"; default the device's).
    """
    device = None
    if platform is None:
        import jax

        device = jax.devices()[0]
        platform = device.platform
    if platform == "tpu":
        return "TPU matrix units (bf16 native)"
    if platform in ("gpu", "cuda", "rocm"):
        cc = compute_capability
        if cc is None and device is not None:
            cc = getattr(device, "compute_capability", None)
        try:
            major = int(str(cc).split(".")[0])
        except ValueError:
            return None
        return f"bf16 tensor cores (compute capability {cc})" if major >= 8 else None
    flags = cpu_flags_here() if cpu_flags is None else cpu_flags
    if "amx_bf16" in flags:
        return "AMX-BF16"
    if "avx512_bf16" in flags:
        return "AVX512-BF16"
    return None


def forced(environ: dict[str, str] | None = None) -> str | None:
    """What ``DANCEJAX_PRECISION`` makes ``auto`` mean: "f32" or "bf16", or None where it
    is unset, empty or "auto". ValueError for another value. ``environ``: default
    ``os.environ``."""
    value = (os.environ if environ is None else environ).get(ENV, "").strip()
    if value in ("", "auto"):
        return None
    if value not in PRECISIONS:
        raise ValueError(f"{ENV} must be one of {', '.join(PRECISIONS)}, got {value!r}")
    return value


def resolve(precision: str = "auto", *, path: str = "batch",
            environ: dict[str, str] | None = None, **detect: Any) -> tuple[str, str]:
    """``precision`` ("auto", "f32" or "bf16") on ``path`` ("batch": chunks of frames per
    call; "live": one frame per call) -> ``("f32" | "bf16", why)``. ``environ`` (default
    ``os.environ``) for :func:`forced`; ``detect`` goes to :func:`native_bf16`.
    ValueError for another name or path, or a bad ``DANCEJAX_PRECISION``."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    if path not in PATHS:
        raise ValueError(f"path must be one of {', '.join(PATHS)}, got {path!r}")
    if precision != "auto":
        return precision, "asked for"
    env = forced(environ)
    if env is not None:
        return env, f"auto: {ENV}={env}"
    if path == "live":
        return "f32", "auto, live: one frame per call, where bf16 is slower"
    why = native_bf16(**detect)
    if why is not None:
        return "bf16", f"auto: {why}"
    return "f32", "auto: no native bf16 matrix units here"


def _bf16_inputs(arrays, dtype=None):
    """nnx.Linear ``promote_dtype`` for bf16 products: inputs and kernel to bfloat16 (the
    product then accumulates in float32: ``preferred_element_type``), bias float32."""
    import jax.numpy as jnp

    inputs, kernel, bias = arrays
    return inputs.astype(jnp.bfloat16), kernel.astype(jnp.bfloat16), bias


def graphdef_for(graphdef, params, precision: str):
    """The structure to run ``params`` in at ``precision`` ("f32" or "bf16", as resolved):
    ``graphdef`` itself for f32; for bf16 the same model with the audio encoder's first
    ``nnx.Linear`` fed bfloat16 inputs and accumulating in float32 (see the module
    docstring for why only that one). The parameters are not changed."""
    if precision == "f32":
        return graphdef
    if precision != "bf16":
        raise ValueError(f"precision must be 'f32' or 'bf16' here, got {precision!r}")
    import jax.numpy as jnp
    from flax import nnx

    from dancejax.nn import cell

    net = cell.merge(graphdef, params)
    first = net.encoder[0]
    first.dtype = jnp.bfloat16
    first.preferred_element_type = jnp.float32
    first.promote_dtype = _bf16_inputs
    new, _ = nnx.split(net, nnx.Param)
    return new
