"""The runtime: model files and bundles load to the library's exact outputs, without torch,
CasADi or coal; bad files and bad states raise one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from safetensors.numpy import save_file

from lyapunov_policy import parse_scene
from lyapunov_policy.avoidance.modulation import ModulatedPolicy
from lyapunov_policy.deploy.bundle import read_bundle, write_bundle, write_bundle_state
from lyapunov_policy.deploy.runtime import RuntimePolicy, load
from lyapunov_policy.errors import ModelFileError, StateError
from lyapunov_policy.policy import AttractorPolicy, SpeedProfile, load_policy, read_policy_file
from tests.deploy.conftest import KINDS, SCENE_3D_TEXT, states

BLOCKED = ("torch", "casadi", "coal")


def _outputs(policy, x: np.ndarray) -> dict[str, np.ndarray]:
    """Batched and one-state velocities and values (the B = 1 paths differ in the library)."""
    return {
        "velocity": policy(x),
        "value": policy.value(x),
        "velocity_one": np.stack([policy(row) for row in x[:4]]),
        "value_one": np.array([policy.value(row) for row in x[:4]]),
    }


def _bundles(model_files, tmp_path: Path) -> dict[str, Path]:
    out = {}
    for kind in KINDS:
        policy = load_policy(model_files[kind])
        out[f"{kind}.npz"] = write_bundle(policy, tmp_path / f"{kind}.npz", "npz")
        out[f"{kind}.st"] = write_bundle(policy, tmp_path / f"{kind}.safetensors")
    return out


def test_runtime_without_torch_casadi_coal(model_files, tmp_path):
    files = {kind: model_files[kind] for kind in KINDS} | _bundles(model_files, tmp_path)
    x = states(np.array([0.8, 0.2]))["random"][:16]
    np.save(tmp_path / "x.npy", x)
    script = textwrap.dedent(
        f"""
        import json, sys
        import numpy as np
        for name in {BLOCKED!r}:
            sys.modules[name] = None  # any import of it raises ImportError
        from lyapunov_policy.deploy.runtime import load
        x = np.load({str(tmp_path / "x.npy")!r})
        files = json.loads({json.dumps({k: str(v) for k, v in files.items()})!r})
        out = {{}}
        for name, path in files.items():
            p = load(path)
            out[name + ".velocity"] = p(x)
            out[name + ".value"] = p.value(x)
            out[name + ".velocity_one"] = np.stack([p(row) for row in x[:4]])
            out[name + ".value_one"] = np.array([p.value(row) for row in x[:4]])
        np.savez({str(tmp_path / "out.npz")!r}, **out)
        for name in {BLOCKED!r}:  # still blocked after the whole run (nobody reset them)
            try:
                __import__(name)
                print(name, "importable")
            except ImportError:
                print(name, "blocked")
        """
    )
    proc = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == [w for m in BLOCKED for w in (m, "blocked")]
    got = np.load(tmp_path / "out.npz")
    for name, path in files.items():
        kind = name.split(".")[0]
        ref = _outputs(load_policy(model_files[kind]), x)
        for key, value in ref.items():  # bit for bit
            np.testing.assert_array_equal(got[f"{name}.{key}"], value, err_msg=f"{name} {key}")
        assert Path(path).exists()


@pytest.mark.parametrize("kind", KINDS)
def test_bundle_is_exact_and_holds_no_training_state(model_files, tmp_path, kind):
    policy = load_policy(model_files[kind])
    path = write_bundle(policy, tmp_path / "b.safetensors")
    runtime = load(path)
    assert isinstance(runtime, RuntimePolicy) and runtime.policy.kind == kind
    x = states(policy.goal)["random"]
    np.testing.assert_array_equal(runtime(x), policy(x))
    np.testing.assert_array_equal(runtime.value(x), policy.value(x))
    v, value = runtime.velocity_and_value(x[0])
    assert v.shape == (2,) and np.ndim(value) == 0
    bundle_kind, arrays, config = read_bundle(path)
    assert bundle_kind == kind
    assert not [k for k in arrays if "train." in k]
    full = read_policy_file(model_files[kind])[1]
    if kind != "seds":  # the Lyapunov checkpoints carry Adam moments and multipliers
        assert [k for k in full if "train." in k]
    if kind == "modulated":
        assert "[[obstacles]]" in config["scene"]
        assert config["inner_config"]["training"] is None


def test_float32_bundle_is_smaller_and_close(model_files, tmp_path):
    policy = load_policy(model_files["lyapunov"])
    full = write_bundle(policy, tmp_path / "f64.npz", "npz")
    half = write_bundle(policy, tmp_path / "f32.npz", "npz", dtype="float32")
    assert half.stat().st_size < full.stat().st_size
    x = states(policy.goal)["random"]
    np.testing.assert_allclose(load(half)(x), policy(x), rtol=1e-5, atol=1e-6)


def test_bundle_scene_of_another_dimension(model_files, tmp_path):
    tensors, config = load_policy(model_files["modulated"]).inference_state()
    config["scene"] = SCENE_3D_TEXT
    path = write_bundle_state("modulated", tensors, config, tmp_path / "bad.npz", "npz")
    with pytest.raises(ModelFileError, match=r"bad\.npz.*2D.*3D"):
        load(path)


def test_unknown_kind_and_format_version(model_files, tmp_path):
    kind, tensors, config = read_policy_file(model_files["seds"])
    meta = {"format": "lyapunov-policy", "kind": "spline", "config": json.dumps(config)}
    save_file(tensors, str(tmp_path / "kind.lp"), metadata=meta)
    with pytest.raises(ModelFileError, match=r"kind\.lp: unknown policy kind 'spline'"):
        load(tmp_path / "kind.lp")
    meta = {"format": "lyapunov-policy", "format_version": "99", "kind": kind}
    save_file(tensors, str(tmp_path / "v99.lp"), metadata=meta | {"config": json.dumps(config)})
    with pytest.raises(ModelFileError, match=r"v99\.lp: file format version '99' is not supported"):
        load(tmp_path / "v99.lp")
    tensors, config = load_policy(model_files["seds"]).inference_state()
    bundle = write_bundle_state("seds", tensors, config, tmp_path / "b.npz", "npz")
    data = dict(np.load(bundle))
    header = json.loads(str(data["__header__"])) | {"format_version": "7"}
    np.savez(tmp_path / "b7.npz", **(data | {"__header__": np.array(json.dumps(header))}))
    with pytest.raises(ModelFileError, match="format version '7' is not supported"):
        load(tmp_path / "b7.npz")
    np.savez(tmp_path / "plain.npz", a=np.zeros(3))
    with pytest.raises(ModelFileError, match=r"plain\.npz: not a lyapunov-policy-bundle file"):
        load(tmp_path / "plain.npz")
    with pytest.raises(ModelFileError, match=r"missing\.lp: no such policy file"):
        load(tmp_path / "missing.lp")


@pytest.mark.parametrize("kind", KINDS)
def test_bad_states(model_files, kind):
    runtime = load(model_files[kind])
    x = states(runtime.goal)["random"][:5]
    x[3, 1] = np.nan
    with pytest.raises(StateError, match=r"state row 3 is not finite"):
        runtime(x)
    with pytest.raises(StateError, match="not finite"):
        runtime.value(np.array([np.inf, 0.0]))
    with pytest.raises(StateError, match="not finite"):
        runtime.velocity_and_value(x)
    with pytest.raises(StateError, match=r"expected positions of shape \(B, 2\)"):
        runtime(np.zeros((4, 3)))


def test_3d_modulation_without_coal(tmp_path):
    """3D clearance is closed-form too: a modulated 3D policy runs with coal unimportable."""
    scene = parse_scene(SCENE_3D_TEXT, where="deploy3d")
    speed = SpeedProfile.for_scene(scene.velocity_limit, scene.scale)
    policy = ModulatedPolicy(AttractorPolicy(scene.goal, speed), scene)
    path = policy.save(tmp_path / "m3.lp")
    x = np.array([[0.3, 0.5, 0.5], [0.2, 0.2, 0.2], [0.45, 0.5, 0.68]])
    script = (
        f"import sys\nfor m in {BLOCKED!r}: sys.modules[m] = None\n"
        "import numpy as np\nfrom lyapunov_policy.deploy.runtime import load\n"
        f"np.save({str(tmp_path / 'v.npy')!r}, load({str(path)!r})(np.array({x.tolist()})))\n"
    )
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    np.testing.assert_array_equal(np.load(tmp_path / "v.npy"), policy(x))
    assert not np.allclose(policy(x), policy.nominal(x))  # the modulation acted
