"""ONNX export: the graph matches the library's NumPy path (onnxruntime, float32 and float64)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lyapunov_policy.deploy.export import export
from lyapunov_policy.errors import ExportError
from lyapunov_policy.learning.lyapunov.policy import LyapunovPolicy
from lyapunov_policy.policy import Policy, load_policy
from tests.deploy.conftest import states

onnx = pytest.importorskip("onnx", reason="the deploy extra (onnx) is not installed")
ort = pytest.importorskip("onnxruntime", reason="the deploy extra (onnxruntime) is not installed")

#: Relative error allowed, max |onnx − numpy| / max |numpy| per output and state set.
RTOL = {"float32": 1e-6, "float64": 1e-12}


def _run(path: Path, x: np.ndarray, dtype: str) -> dict[str, np.ndarray]:
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    names = [o.name for o in session.get_outputs()]
    return dict(zip(names, session.run(None, {"state": x.astype(dtype)}), strict=True))


def _reference(policy: Policy, x: np.ndarray) -> dict[str, np.ndarray]:
    """The library's velocity, V and ∇V at x (B, d), float64."""
    velocity, value = policy.velocity_and_value(x)
    if isinstance(policy, LyapunovPolicy):
        gradient = policy.value_and_gradient(x)[1]
    else:
        gradient = 2.0 * (x - policy.goal)
    return {"velocity": velocity, "value": value, "gradient": gradient}


def _relative(a: np.ndarray, b: np.ndarray) -> float:
    scale = float(np.max(np.abs(b)))
    err = float(np.max(np.abs(a.astype(np.float64) - b)))
    return err / scale if scale > 0 else err


@pytest.mark.parametrize("dtype", ["float64", "float32"])
@pytest.mark.parametrize("kind", ["lyapunov", "seds"])
def test_graph_matches_numpy(model_files, tmp_path, kind, dtype):
    path = export(model_files[kind], tmp_path / "m.onnx", dtype=dtype).path
    policy = load_policy(model_files[kind])
    for name, x in states(policy.goal).items():
        if name != "goal":  # the graph sees x in its dtype: compare at the rounded states
            x = x.astype(dtype).astype(np.float64)
        got, ref = _run(path, x, dtype), _reference(policy, x)
        for out in ("velocity", "value", "gradient"):
            assert got[out].dtype == np.dtype(dtype)
            assert got[out].shape == ref[out].shape
            rel = _relative(got[out], ref[out])
            assert rel <= RTOL[dtype], f"{kind} {dtype} {name} {out}: relative error {rel:.2e}"


@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_goal_is_exact_equilibrium(model_files, tmp_path, dtype):
    policy = load_policy(model_files["lyapunov"])
    path = export(model_files["lyapunov"], tmp_path / "m.onnx", dtype=dtype).path
    got = _run(path, np.vstack([policy.goal, policy.goal]), dtype)
    assert np.all(got["value"] == 0.0)
    assert np.all(got["velocity"] == 0.0)
    assert np.all(np.isfinite(got["gradient"]))


def test_graph_validates_and_names_its_io(model_files, tmp_path):
    path = export(model_files["lyapunov"], tmp_path / "m.onnx").path
    model = onnx.load(str(path))
    onnx.checker.check_model(model, full_check=True)
    assert [i.name for i in model.graph.input] == ["state"]
    assert [o.name for o in model.graph.output] == ["velocity", "value", "gradient"]
    props = {p.key: p.value for p in model.metadata_props}
    assert props["kind"] == "lyapunov" and props["dimension"] == "2"
    assert model.opset_import[0].version == 17


def test_opsets_agree(model_files, tmp_path):
    """Opset 13 (ReduceMax axes as an attribute) and 18 (as an input) give the same graph."""
    policy = load_policy(model_files["seds"])
    x = states(policy.goal)["random"]
    a = _run(export(model_files["seds"], tmp_path / "a.onnx", opset=13).path, x, "float64")
    b = _run(export(model_files["seds"], tmp_path / "b.onnx", opset=18).path, x, "float64")
    for out in a:
        np.testing.assert_array_equal(a[out], b[out])


def test_modulated_exports_its_nominal_policy(model_files, tmp_path):
    result = export(model_files["modulated"], tmp_path / "m.onnx")
    assert result.kind == "modulated" and result.exported_kind == "lyapunov"
    assert "nominal" in result.note and "modulation" in result.note
    modulated = load_policy(model_files["modulated"])
    x = np.array([[0.3, 0.5], [0.5, 0.37]])  # beside the block: the modulation acts
    got = _run(result.path, x, "float64")["velocity"]
    nominal = modulated.nominal(x)
    assert _relative(got, nominal) <= RTOL["float64"]
    assert not np.allclose(got, modulated(x), atol=1e-6)


def test_bad_opset_and_dtype(model_files, tmp_path):
    with pytest.raises(ExportError, match="opset 9 is not supported"):
        export(model_files["lyapunov"], tmp_path / "m.onnx", opset=9)
    with pytest.raises(ExportError, match="unknown dtype 'float16'"):
        export(model_files["lyapunov"], tmp_path / "m.onnx", dtype="float16")
    assert list(tmp_path.iterdir()) == []
