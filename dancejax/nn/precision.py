"""Precision of generation: a sampling choice, not part of a model (no config key).

* ``f32``: every matrix product in float32, as the model was trained.
* ``bf16``: every matrix product (the audio MLP, both LSTM stacks' gates, the head) takes
  bfloat16 inputs and accumulates in float32 (``preferred_element_type``); the parameters
  stay float32 in the checkpoint and are cast inside the compiled program, once per call
  (the cast is loop-invariant). On hardware with native bf16 matrix units this is about
  twice as fast for the same dance: on the bundled model the bf16 dance stays within 0.1°
  mean and 1.5° max of the f32 one over a 3-minute song (``tests/nn/test_precision.py``).
* ``auto`` (the default of ``sample.py``): ``bf16`` where the hardware has native bf16
  matrix units (AMX-BF16 or AVX512-BF16 on x86; bf16 tensor cores on a GPU of compute
  capability 8.0 or newer; any TPU), ``f32`` elsewhere, where bf16 is emulated and only
  slower. :func:`resolve` says which and why (``sample.py --debug`` prints it).
"""

from __future__ import annotations

from typing import Any

PRECISIONS = ("auto", "f32", "bf16")

__all__ = ["PRECISIONS", "graphdef_for", "native_bf16", "resolve"]


def _cpu_flags() -> frozenset[str]:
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
    flags = _cpu_flags() if cpu_flags is None else cpu_flags
    if "amx_bf16" in flags:
        return "AMX-BF16"
    if "avx512_bf16" in flags:
        return "AVX512-BF16"
    return None


def resolve(precision: str = "auto", **detect: Any) -> tuple[str, str]:
    """``precision`` ("auto", "f32" or "bf16") -> ``("f32" | "bf16", why)``; ``detect``
    goes to :func:`native_bf16`. ValueError for another name."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    if precision != "auto":
        return precision, "asked for"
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
    ``graphdef`` itself for f32; for bf16 the same model with every ``nnx.Linear`` fed
    bfloat16 inputs and accumulating in float32. The parameters are not changed."""
    if precision == "f32":
        return graphdef
    if precision != "bf16":
        raise ValueError(f"precision must be 'f32' or 'bf16' here, got {precision!r}")
    import jax.numpy as jnp
    from flax import nnx

    from dancejax.nn import cell

    net = cell.merge(graphdef, params)
    for _, node in nnx.iter_graph(net):
        if isinstance(node, nnx.Linear):
            node.dtype = jnp.bfloat16
            node.preferred_element_type = jnp.float32
            node.promote_dtype = _bf16_inputs
    new, _ = nnx.split(net, nnx.Param)
    return new

