"""finetune.control_check: a control may change log_std only; anything else is named."""

from __future__ import annotations

import numpy as np
from safetensors.numpy import save_file

from finetune.control_check import differing_tensors, main


def _folder(tmp_path, name, **tensors):
    d = tmp_path / name
    d.mkdir()
    save_file(tensors, str(d / "model.safetensors"))
    return d


def test_log_std_alone_may_differ(tmp_path, capsys) -> None:
    w = np.arange(6, dtype=np.float32).reshape(2, 3)
    a = _folder(tmp_path, "a", **{"head.weight": w, "log_std": np.zeros(4, np.float32)})
    b = _folder(tmp_path, "b", **{"head.weight": w.copy(), "log_std": np.ones(4, np.float32)})
    assert differing_tensors(a, b) == []
    assert main([str(a), str(b)]) == 0


def test_a_changed_or_missing_tensor_is_named(tmp_path, capsys) -> None:
    w = np.arange(6, dtype=np.float32).reshape(2, 3)
    w2 = w.copy()
    w2[1, 2] = np.nextafter(w2[1, 2], np.float32(np.inf))  # one ulp
    a = _folder(tmp_path, "a", **{"head.weight": w, "lstm.bias": np.zeros(2, np.float32)})
    b = _folder(tmp_path, "b", **{"head.weight": w2})
    assert differing_tensors(a, b) == ["head.weight", "lstm.bias (only in the start)"]
    assert main([str(a), str(b)]) == 1
    assert "differs" in capsys.readouterr().err


def test_a_missing_folder_is_a_clear_error(tmp_path, capsys) -> None:
    a = _folder(tmp_path, "a", w=np.zeros(1, np.float32))
    assert main([str(a), str(tmp_path / "nope")]) == 2
    assert "model.safetensors: no such file" in capsys.readouterr().err
