"""The ``inference_dtype="int8"`` path of ``teleop_lstm``'s ``select_action``: one C call per frame.

Why C: at batch 1 on one CPU thread the fp32 model streams 9.9 MB of weights per frame (more than
the L3 cache of the reference machine), and PyTorch's quantised ops (fbgemm / oneDNN
``linear_dynamic``) cost ~50 µs of fixed overhead each, more than the arithmetic; so the whole
frame (VR encoding, encoders, trunk, LSTM cell, head) runs in ``int8_step.c`` behind one ctypes
call, with int8 weights in memory and int8 weight × int16 activation → int32 dot products (AVX2
where the host has it, a plain loop otherwise).

Quantisation (from the fp32 parameters, at the first ``select_action``; checkpoints stay fp32):
weights per output row, symmetric, |q| ≤ 127; activations per call and vector, symmetric int16
(|q| ≤ 32767, less for rows longer than 516 inputs, see ``K_MAX_INT8``), so the activation
rounding is ~256× finer than int8's and the error left is the weights'. fp32 weights are kept
where int8 costs accuracy for little speed: the first layer of each encoder (its inputs mix
units: m, m/s, rad/s) and the action head (its MLP and the output layer, whose weight rounding
goes straight into the action; measured on the trained BC checkpoint, these two layers gave two
thirds of the int8-weight deviation).

The library is compiled once per source/compiler/CPU with the host C compiler (``$CC``, else
``cc``) at ``-O3 -march=native`` into ``$TELEOP_LSTM_KERNEL_CACHE`` (default
``~/.cache/lerobot_policy_teleop_lstm``). On loading it, the ctypes mirrors of its structs are
checked against the layout the library reports (:func:`check_layout`).
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
from ctypes import POINTER, byref, c_char_p, c_float, c_int, c_int32, c_int64, c_void_p
from pathlib import Path

import numpy as np
import torch
from teleop_lstm_constants import ACTION_DIM, STATE_DIM, VR_DIM
from torch import Tensor, nn

SOURCE = Path(__file__).with_name("int8_step.c")
CFLAGS: tuple[str, ...] = ("-O3", "-march=native", "-fPIC", "-shared")
ACTIVATION_IDS: dict[type[nn.Module], int] = {
    nn.ELU: 0,
    nn.ReLU: 1,
    nn.SiLU: 2,
    nn.Tanh: 3,
    nn.GELU: 4,
}
K_ALIGN = 32  # int8 row length multiple of the AVX2 kernel
# Longest int8 row. The int32 sum of a row is at most K · 127 · qmax, so the C kernel lowers the
# activations' range from 32767 to 2^31 / (127 K) beyond K = 516; past this length that range
# would be coarse, and the layer keeps fp32 weights instead.
K_MAX_INT8 = 4096
N_ALIGN = 4  # rows per kernel iteration


class _Linear(ctypes.Structure):
    _fields_ = [
        ("w8", c_void_p),
        ("wscale", c_void_p),
        ("wt", c_void_p),
        ("bias", c_void_p),
        ("n", c_int32),
        ("k", c_int32),
        ("kp", c_int32),
        ("unused", c_int32),
    ]


class _Mlp(ctypes.Structure):
    _fields_ = [
        ("layers", POINTER(_Linear)),
        ("ln_w", c_void_p),
        ("ln_b", c_void_p),
        ("ln_eps", c_float),
        ("n_layers", c_int32),
        ("out", c_int32),
    ]


class _Model(ctypes.Structure):
    _fields_ = [
        *[(name, _Mlp) for name in ("vr", "proprio", "task", "trunk", "head")],
        ("out", _Linear),
        ("lstm_ih", POINTER(_Linear)),
        ("lstm_hh", POINTER(_Linear)),
        ("vr_lin", c_void_p),
        ("vr_quad", c_void_p),
        *[(name, c_void_p) for name in ("fa", "fb", "fcat", "fgates", "fin", "q16", "acc")],
        *[
            (name, c_int32)
            for name in (
                "n_lstm",
                "hidden",
                "history",
                "act",
                "action_dim",
                "state_dim",
                "task_dim",
                "vr_dim",
            )
        ],
    ]


def _cache_dir() -> Path:
    env = os.environ.get("TELEOP_LSTM_KERNEL_CACHE")
    if env:
        return Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "lerobot_policy_teleop_lstm"


def _cpu_flags() -> str:
    """The host's CPU feature line (part of the cache key: the build uses -march=native)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith(("flags", "Features")):
                return line
    except OSError:
        pass
    return platform.processor()


MIRRORS: dict[str, type[ctypes.Structure]] = {"Linear": _Linear, "Mlp": _Mlp, "Model": _Model}
"""The ctypes mirror of each struct of ``int8_step.c``, by the struct's C name; checked against
the compiled library's own layout (:func:`check_layout`) whenever the library is loaded."""


def c_layout(lib: ctypes.CDLL) -> dict[str, dict[str | None, tuple[int, int]]]:
    """The structs' layout as the compiled library reports it (``teleop_int8_layout``):
    ``{struct: {field: (offset, size)}}`` in bytes, fields in declaration order; the key None
    holds ``(0, sizeof(struct))``."""
    fn = lib.teleop_int8_layout
    fn.restype = c_int
    fn.argtypes = [c_int, *[POINTER(c_char_p)] * 2, *[POINTER(c_int64)] * 2]
    out: dict[str, dict[str | None, tuple[int, int]]] = {}
    typ, field, offset, size = c_char_p(), c_char_p(), c_int64(), c_int64()
    i = 0
    while fn(i, byref(typ), byref(field), byref(offset), byref(size)):
        name = field.value.decode() if field.value is not None else None
        out.setdefault(typ.value.decode(), {})[name] = (offset.value, size.value)
        i += 1
    return out


def layout_mismatches(
    lib: ctypes.CDLL, mirrors: dict[str, type[ctypes.Structure]] | None = None
) -> list[str]:
    """Where the ctypes ``mirrors`` (default :data:`MIRRORS`) disagree with the library's
    structs, one line per struct or field (``Struct.field: …``, offsets and sizes in bytes);
    empty when every mirror matches."""
    layout = c_layout(lib)
    problems = []
    for name, mirror in (MIRRORS if mirrors is None else mirrors).items():
        if name in layout:
            problems += _struct_mismatches(name, layout[name], mirror)
        else:
            problems.append(f"{name}: no such struct in the library (it has {', '.join(layout)})")
    return problems


def _struct_mismatches(
    name: str, c: dict[str | None, tuple[int, int]], mirror: type[ctypes.Structure]
) -> list[str]:
    """The mismatches of one mirror against its C struct's ``(offset, size)`` by field."""
    who = mirror.__name__
    mine = {
        f[0]: (getattr(mirror, f[0]).offset, getattr(mirror, f[0]).size) for f in mirror._fields_
    }
    out = []
    if ctypes.sizeof(mirror) != c[None][1]:
        out.append(f"{name}: sizeof {c[None][1]} B in C, {ctypes.sizeof(mirror)} B in {who}")
    for field, (off, size) in c.items():
        if field is None:
            continue
        if field not in mine:
            out.append(f"{name}.{field}: offset {off}, {size} B in C; missing from {who}")
        elif mine[field] != (off, size):
            m_off, m_size = mine[field]
            out.append(f"{name}.{field}: offset {off}, {size} B in C; {m_off}, {m_size} B in {who}")
    out += [f"{name}.{f}: in {who}, not in the C struct" for f in mine if f not in c]
    return out


def check_layout(
    lib: ctypes.CDLL, mirrors: dict[str, type[ctypes.Structure]] | None = None
) -> None:
    """Raise RuntimeError naming each struct and field where a ctypes mirror (default
    :data:`MIRRORS`) disagrees with the compiled struct: the C call would read garbage."""
    problems = layout_mismatches(lib, mirrors)
    if problems:
        raise RuntimeError(
            f"teleop_lstm inference_dtype='int8': the ctypes mirrors in {Path(__file__).name} "
            f"disagree with the structs of {SOURCE.name} (make the mirror match the C struct): "
            + "; ".join(problems)
        )


@functools.cache
def load_library() -> ctypes.CDLL:
    """The compiled ``int8_step.c`` (built on first use, then cached on disk).

    Raises RuntimeError saying how to fix a missing or failing C compiler, or naming the struct
    and field where a ctypes mirror disagrees with the compiled struct (:func:`check_layout`)."""
    cc = os.environ.get("CC", "cc")
    cc_path = shutil.which(cc)
    if cc_path is None:
        raise RuntimeError(
            f"teleop_lstm inference_dtype='int8' compiles {SOURCE.name} with a C compiler, and "
            f"{cc!r} is not on PATH: install one (e.g. apt-get install gcc), point $CC at one, "
            "or use inference_dtype='float32'"
        )
    src = SOURCE.read_bytes()
    key = hashlib.sha256(
        b"\0".join(
            [src, cc_path.encode(), " ".join(CFLAGS).encode(), platform.machine().encode()]
            + [_cpu_flags().encode()]
        )
    ).hexdigest()[:16]
    out_dir = _cache_dir()
    lib_path = out_dir / f"int8_step-{key}.so"
    if not lib_path.is_file():
        out_dir.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(suffix=".so", dir=out_dir)
        os.close(fd)
        cmd = [cc_path, *CFLAGS, "-o", tmp, str(SOURCE), "-lm"]
        res = subprocess.run(cmd, capture_output=True, text=True)
        if res.returncode != 0:
            os.unlink(tmp)
            raise RuntimeError(
                f"teleop_lstm inference_dtype='int8': compiling {SOURCE} failed "
                f"({' '.join(cmd)}):\n{res.stderr.strip()}\nUse another compiler ($CC) or "
                "inference_dtype='float32'"
            )
        os.replace(tmp, lib_path)  # atomic: concurrent builders race harmlessly
    lib = ctypes.CDLL(str(lib_path))
    lib.teleop_int8_step.restype = c_int
    lib.teleop_int8_step.argtypes = [c_void_p, c_int, *[c_void_p] * 3, c_int, *[c_void_p] * 9]
    lib.teleop_hand_context.restype = c_int
    lib.teleop_hand_context.argtypes = [c_int, c_int, *[c_void_p] * 3, c_float, c_float, c_void_p]
    check_layout(lib)
    return lib


def quantize_rows(w: Tensor) -> tuple[np.ndarray, np.ndarray]:
    """Per-row symmetric int8 of ``w`` (n, k) → (q (n4, kp) int8, zero-padded; scale (n,)
    float32) with ``w ≈ q[:n, :k] * scale[:, None]``."""
    w = w.detach().to("cpu", torch.float32)
    n, k = w.shape
    amax = w.abs().amax(1)
    scale = torch.where(amax > 0, amax / 127.0, torch.ones_like(amax))
    q = torch.round(w / scale[:, None]).clamp_(-127, 127).to(torch.int8)
    n4, kp = -(-n // N_ALIGN) * N_ALIGN, -(-k // K_ALIGN) * K_ALIGN
    out = np.zeros((n4, kp), dtype=np.int8)
    out[:n, :k] = q.numpy()
    return out, scale.numpy().astype(np.float32)


def dequantize_rows(q: np.ndarray, scale: np.ndarray, k: int) -> Tensor:
    """Inverse of :func:`quantize_rows`: the (n, k) float32 weights the int8 path uses."""
    return torch.from_numpy(q[: scale.shape[0], :k].astype(np.float32) * scale[:, None])


class Int8Step:
    """A frozen int8 copy of a :class:`TeleopLSTMPolicy` that runs one frame per C call.

    Made from the policy's parameters at construction; :meth:`stale` tells when they changed
    in place since, so the caller can rebuild. Not thread-safe:
    one scratch buffer per instance.
    """

    def __init__(self, policy: nn.Module) -> None:  # a TeleopLSTMPolicy (this module is below it)
        self.lib = load_library()
        """The loaded kernel library (also :func:`hand_context`'s)."""
        self._keep: list[object] = []  # owners of every buffer the C struct points to
        self.weight_bytes = 0  # of the weight matrices the frame streams (int8 and fp32)
        # fp32 weights: each encoder's first layer (mixed units) and the action head (sensitive).
        cfg = policy.config
        self._params = list(policy.parameters())
        self._versions = [p._version for p in self._params]
        act = ACTIVATION_IDS[type(policy.vr_encoder[1])]
        frame = STATE_DIM + ACTION_DIM
        widths = [32, cfg.history * frame]
        m = _Model()
        m.vr = self._mlp(policy.vr_encoder, fp32_first=True, widths=widths)
        m.proprio = self._mlp(policy.proprio_encoder, fp32_first=True, widths=widths)
        m.task = self._mlp(policy.task_encoder, fp32_first=True, widths=widths)
        m.trunk = self._mlp(policy.trunk, fp32_first=False, widths=widths)
        m.head = self._mlp(policy.head[0], fp32_first=True, fp32_all=True, widths=widths)
        m.out = self._linear(policy.head[1], fp32=True, widths=widths)
        hd, n_lstm = cfg.lstm_hidden, cfg.lstm_layers
        ih = (_Linear * n_lstm)()
        hh = (_Linear * n_lstm)()
        lstm = policy.lstm
        for layer in range(n_lstm):
            w_ih, w_hh = (getattr(lstm, f"weight_{s}_l{layer}") for s in ("ih", "hh"))
            b = getattr(lstm, f"bias_ih_l{layer}") + getattr(lstm, f"bias_hh_l{layer}")
            ih[layer] = self._linear_from(w_ih, b, fp32=False, widths=widths)
            hh[layer] = self._linear_from(w_hh, None, fp32=False, widths=widths)
        self._keep += [ih, hh]
        m.lstm_ih, m.lstm_hh = ih, hh
        m.vr_lin = self._array(policy._vr_lin)
        m.vr_quad = self._array(policy._vr_quad)
        cat = m.vr.out + m.proprio.out + m.task.out
        head_out = m.head.out
        wmax = max(widths)
        sizes = {
            "fa": wmax,
            "fb": wmax,
            "fcat": max(cat, 4 * hd),
            "fgates": max(4 * hd + m.trunk.out, head_out),
            "fin": 32 + cfg.history * frame,
        }
        for name, size in sizes.items():
            setattr(m, name, self._array(np.zeros(size, np.float32)))
        kmax = -(-wmax // K_ALIGN) * K_ALIGN
        m.q16 = self._array(np.zeros(kmax, np.int16))  # the int16 activations of one layer
        m.acc = self._array(np.zeros(-(-wmax // N_ALIGN) * N_ALIGN, np.int32))
        m.n_lstm, m.hidden, m.history, m.act = n_lstm, hd, cfg.history, act
        m.action_dim, m.state_dim, m.vr_dim = ACTION_DIM, STATE_DIM, VR_DIM
        m.task_dim = policy.context_dim  # the context: observation.task (+ the hand error)
        self._model = m
        self._model_ptr = ctypes.addressof(m)
        self.history, self.hidden, self.n_lstm = cfg.history, hd, n_lstm

    # ---------------------------------------------------------------- building
    def _array(self, x: Tensor | np.ndarray) -> int:
        """Address of a C-contiguous copy of ``x`` kept alive with this object."""
        if isinstance(x, Tensor):
            x = x.detach().to("cpu", torch.float32).numpy()
        a = np.ascontiguousarray(x)
        self._keep.append(a)
        return a.ctypes.data

    def _linear_from(self, w: Tensor, b: Tensor | None, fp32: bool, widths: list[int]) -> _Linear:
        n, k = w.shape
        widths += [n, k]
        lin = _Linear(n=n, k=k)
        if fp32 or k > K_MAX_INT8:
            lin.wt = self._array(w.detach().t())
            lin.kp = k
            self.weight_bytes += 4 * n * k
        else:
            q, s = quantize_rows(w)
            lin.w8, lin.wscale, lin.kp = self._array(q), self._array(s), q.shape[1]
            self.weight_bytes += q.nbytes
        lin.bias = self._array(b) if b is not None else None
        return lin

    def _linear(self, mod: nn.Linear, fp32: bool, widths: list[int]) -> _Linear:
        return self._linear_from(mod.weight, mod.bias, fp32, widths)

    def _mlp(
        self, seq: nn.Sequential, fp32_first: bool, widths: list[int], fp32_all: bool = False
    ) -> _Mlp:
        lins = [m for m in seq if isinstance(m, nn.Linear)]
        arr = (_Linear * max(len(lins), 1))()
        for i, mod in enumerate(lins):
            arr[i] = self._linear(mod, fp32_all or (fp32_first and i == 0), widths)
        self._keep.append(arr)
        out = _Mlp(layers=arr, n_layers=len(lins))
        ln = seq[-1] if len(seq) and isinstance(seq[-1], nn.LayerNorm) else None
        out.out = lins[-1].out_features if lins else 0
        if ln is not None:
            out.ln_w, out.ln_b, out.ln_eps = self._array(ln.weight), self._array(ln.bias), ln.eps
        return out

    # ---------------------------------------------------------------- running
    def stale(self) -> bool:
        """Whether the parameters changed in place since this copy was made (an optimiser
        step, ``load_state_dict``: each bumps the tensor's version counter). Replaced
        parameter objects are the caller's to notice (the policy drops its copy then)."""
        return [p._version for p in self._params] != self._versions

    def __call__(
        self,
        vr: Tensor,
        state: Tensor,
        task: Tensor,
        carry: tuple[Tensor, ...] | None,  # a Carry
    ) -> tuple[Tensor, tuple[Tensor, Tensor, Tensor, Tensor]]:
        """One frame of (B, ·) float32 CPU inputs from ``carry`` (None: episode start) →
        (mean (B, 28), (hist (B, history − 1, 56), h, c (layers, B, hidden), mean)), mean
        normalised like the fp32 path's.."""
        b = state.shape[0]
        vr, state, task = (_f32(x) for x in (vr, state, task))
        mean = torch.empty(b, ACTION_DIM)
        hist = torch.empty(b, self.history - 1, STATE_DIM + ACTION_DIM)
        h = torch.empty(self.n_lstm, b, self.hidden)
        c = torch.empty(self.n_lstm, b, self.hidden)
        if carry is None:
            cptr = [None] * 5
        else:
            cptr = [
                _f32(x).data_ptr()
                for x in (carry.hist, carry.vr_prev, carry.h, carry.c, carry.last_action)
            ]
        self.lib.teleop_int8_step(
            self._model_ptr,
            b,
            vr.data_ptr(),
            state.data_ptr(),
            task.data_ptr(),
            carry is not None,
            *cptr,
            mean.data_ptr(),
            hist.data_ptr(),
            h.data_ptr(),
            c.data_ptr(),
        )
        return mean, (hist, h, c, mean)


def hand_context(
    lib: ctypes.CDLL, task: Tensor, vr: Tensor, hand: Tensor, scale_m: float, scale_rad: float
) -> Tensor:
    """The context input (B, 6 + 12) of ``TeleopLSTMPolicy.context_input`` in one C call, from
    float32 CPU ``task`` (B, 6), ``vr`` and ``hand`` (B, 14): the same numbers as the torch
    ``hand_error`` path up to float32 rounding (tested)."""
    task, vr, hand = (_f32(x) for x in (task, vr, hand))
    b, t = task.shape
    out = torch.empty(b, t + 12)
    lib.teleop_hand_context(
        b,
        t,
        task.data_ptr(),
        vr.data_ptr(),
        hand.data_ptr(),
        1.0 / scale_m,
        1.0 / scale_rad,
        out.data_ptr(),
    )
    return out


def _f32(x: Tensor) -> Tensor:
    """``x`` as a contiguous float32 CPU tensor (no copy when it already is one)."""
    if x.dtype != torch.float32 or not x.is_contiguous():
        x = x.to(torch.float32).contiguous()
    if x.device.type != "cpu":
        raise ValueError(
            f"teleop_lstm inference_dtype='int8' runs on CPU; got an input on {x.device}: move "
            "the batch and the policy to CPU, or use inference_dtype='float32'"
        )
    return x
