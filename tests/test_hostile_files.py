"""Hostile files: track files and model weights that are non-finite, out of range, mis-shaped or damaged.

Every bad file is refused with one error type and a one-line message that names the file (and, for
tracks, the key): TrackError for tracks, ModelLoadError for the switcher, PerceptionLoadError (a
ModelLoadError) for DroNet/CovNet. Default weights come from the installed package, whatever the
working directory; `weights_dir` selects another folder.
"""

from __future__ import annotations

import hashlib
import io
import json
import shutil
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from models.runtime.perception import DEFAULT_WEIGHTS, PerceptionLoadError, default_paths, load_perception
from models.runtime.switcher import default_switcher_path, load_switcher
from models.runtime.version import ModelLoadError
from sim_bridge.world.tracks import MAX_GATES, TrackError, load_track

WEIGHTS = Path(__file__).resolve().parents[1] / "models" / "weights"


def one_line(exc: BaseException) -> str:
    text = str(exc)
    assert text and "\n" not in text, f"not one line: {text!r}"
    return text


# ---------------------------------------------------------------------------- track files

GATE = '{"position_ned_m": [6, 0, -2], "yaw_rad": 0}'
START = '{"position_ned_m": [0, 0, 0], "yaw_rad": 0}'


def track_json(gates: str = f"[{GATE}]", start: str = START, name: str = '"t"') -> str:
    return f'{{"name": {name}, "gates": {gates}, "start": {start}}}'


def gate_json(pos: str = "[6, 0, -2]", yaw: str = "0") -> str:
    return f'[{{"position_ned_m": {pos}, "yaw_rad": {yaw}}}]'


HUGE_INT = "1" + "0" * 400

JSON_NUMBERS = [  # (case, file text, key named in the error)
    ("1e400 is inf", track_json(gate_json("[1e400, 0, -2]")), "gates[0].position_ned_m[0]"),
    ("-1e400", track_json(gate_json("[6, -1e400, -2]")), "gates[0].position_ned_m[1]"),
    ("integer too large for a float", track_json(gate_json(f"[{HUGE_INT}, 0, -2]")), "gates[0].position_ned_m[0]"),
    ("NaN literal", track_json(gate_json("[6, NaN, -2]")), "gates[0].position_ned_m[1]"),
    ("Infinity yaw", track_json(gate_json(yaw="Infinity")), "gates[0].yaw_rad"),
    ("huge-integer yaw", track_json(gate_json(yaw=HUGE_INT)), "gates[0].yaw_rad"),
    ("-Infinity start", track_json(start='{"position_ned_m": [-Infinity, 0, 0], "yaw_rad": 0}'),
     "start.position_ned_m[0]"),
    ("position 20 km away", track_json(gate_json("[6, 20000, -2]")), "gates[0].position_ned_m[1]"),
    ("gate 1e300 m up", track_json(gate_json("[6, 0, -1e300]")), "gates[0].position_ned_m[2]"),
    ("yaw in degrees", track_json(gate_json(yaw="90")), "gates[0].yaw_rad"),
    ("yaw 1e300", track_json(gate_json(yaw="1e300")), "gates[0].yaw_rad"),
    ("start yaw NaN", track_json(start='{"position_ned_m": [0, 0, 0], "yaw_rad": NaN}'), "start.yaw_rad"),
    ("start in the air", track_json(start='{"position_ned_m": [0, 0, -3], "yaw_rad": 0}'), "start.position_ned_m[2]"),
    ("gate under ground", track_json(gate_json("[6, 0, 0.5]")), "gates[0].position_ned_m[2]"),
]

JSON_SHAPES = [
    ("number as string", track_json(gate_json('["6", 0, -2]')), "gates[0].position_ned_m[0]"),
    ("boolean", track_json(gate_json("[true, 0, -2]")), "gates[0].position_ned_m[0]"),
    ("null", track_json(gate_json("[null, 0, -2]")), "gates[0].position_ned_m[0]"),
    ("nested list", track_json(gate_json("[[6], 0, -2]")), "gates[0].position_ned_m[0]"),
    ("two numbers", track_json(gate_json("[6, 0]")), "gates[0].position_ned_m"),
    ("four numbers", track_json(gate_json("[6, 0, -2, 1]")), "gates[0].position_ned_m"),
    ("position object", track_json(gate_json('{"n": 6}')), "gates[0].position_ned_m"),
    ("yaw list", track_json(gate_json(yaw="[0]")), "gates[0].yaw_rad"),
    ("no gates", track_json(gates="[]"), "gates"),
    ("gates an object", track_json(gates="{}"), "gates"),
    ("gates missing", '{"name": "t", "start": ' + START + "}", "gates"),
    ("gate a number", track_json(gates="[1]"), "gates[0]"),
    ("gate without yaw", track_json(gates='[{"position_ned_m": [6, 0, -2]}]'), "gates[0].yaw_rad"),
    (f"{MAX_GATES + 1} gates", track_json(gates="[" + ",".join([GATE] * (MAX_GATES + 1)) + "]"), "gates"),
    ("start missing", '{"name": "t", "gates": [' + GATE + "]}", "start"),
    ("start a list", track_json(start="[0, 0, 0]"), "start"),
    ("name a number", track_json(name="7"), "name"),
    ("name 10k characters", track_json(name='"' + "x" * 10_000 + '"'), "name"),
    ("name with a newline", track_json(name='"a\\nb"'), "name"),
    ("top level a list", "[1, 2, 3]", "top level"),
]

JSON_DAMAGE = [
    ("empty file", "", "not valid JSON"),
    ("truncated", track_json()[:40], "not valid JSON"),
    ("not JSON", "gates = 1", "not valid JSON"),
    ("nested 100k deep", "[" * 100_000 + "]" * 100_000, "nested too deeply"),
    ("over 1 MiB", " " * (1 << 20) + track_json(), "larger than"),
]

TOML_GOOD_START = 'name = "t"\nstart = { position_ned_m = [0, 0, 0], yaw_rad = 0 }\n'
TOML_CASES = [
    ("1e400 is inf", TOML_GOOD_START + "[[gates]]\nposition_ned_m = [1e400, 0, -2]\nyaw_rad = 0\n",
     "gates[0].position_ned_m[0]"),
    ("integer too large for a float",
     TOML_GOOD_START + f"[[gates]]\nposition_ned_m = [6, 0, -2]\nyaw_rad = {HUGE_INT}\n", "gates[0].yaw_rad"),
    ("nan", TOML_GOOD_START + "[[gates]]\nposition_ned_m = [6, nan, -2]\nyaw_rad = 0\n", "gates[0].position_ned_m[1]"),
    ("-inf yaw", TOML_GOOD_START + "[[gates]]\nposition_ned_m = [6, 0, -2]\nyaw_rad = -inf\n", "gates[0].yaw_rad"),
    ("string position", TOML_GOOD_START + '[[gates]]\nposition_ned_m = "6,0,-2"\nyaw_rad = 0\n',
     "gates[0].position_ned_m"),
    ("date as number", TOML_GOOD_START + "[[gates]]\nposition_ned_m = [1979-05-27, 0, -2]\nyaw_rad = 0\n",
     "gates[0].position_ned_m[0]"),
    ("no gates", TOML_GOOD_START + "gates = []\n", "gates"),
    ("not TOML", "name = \n", "not valid TOML"),
    ("binary", "\udcff", "not valid TOML"),
]


def _write(path: Path, text: str) -> Path:
    path.write_bytes(text.encode("utf-8", "surrogateescape"))
    return path


TRACK_CASES = ([(c, t, k, "json") for c, t, k in JSON_NUMBERS + JSON_SHAPES + JSON_DAMAGE]
               + [(c, t, k, "toml") for c, t, k in TOML_CASES])


@pytest.mark.parametrize("case, text, words, suffix", TRACK_CASES, ids=[f"{c[3]}-{c[0]}" for c in TRACK_CASES])
def test_track_file_faults(tmp_path: Path, case: str, text: str, words: str, suffix: str) -> None:
    # bad numbers, wrong shapes, damaged files: one line naming the file and what is wrong
    path = _write(tmp_path / f"course.{suffix}", text)
    with pytest.raises(TrackError) as info:
        load_track(path)
    msg = one_line(info.value)
    assert str(path) in msg and words in msg, msg


TRACK_NAMES = [
    ("missing file", lambda d: str(d / "nope.json"), "no such file"),
    ("a directory", lambda d: str(d), "not a file"),
    ("name too long for the file system", lambda d: str(d / ("x" * 5000 + ".json")), "track"),
    ("random seed not a number", lambda d: "random:abc", "random:SEED"),
    ("random seed negative", lambda d: "random:-1", "random:SEED"),
    ("random seed 5000 digits", lambda d: "random:" + "9" * 5000, "random:SEED"),
    ("random seed unicode digits", lambda d: "random:\u0663", "random:SEED"),
]


@pytest.mark.parametrize("case, make, words", TRACK_NAMES, ids=[c[0] for c in TRACK_NAMES])
def test_track_names(tmp_path: Path, case: str, make: Callable[[Path], str], words: str) -> None:
    with pytest.raises(TrackError) as info:
        load_track(make(tmp_path))
    assert words in one_line(info.value)


def test_a_sane_track_file_still_loads(tmp_path: Path) -> None:
    track = load_track(_write(tmp_path / "ok.json", track_json(gate_json("[9999, -9999, -2]", "-6.28"))))
    assert track.gates[0].position_ned_m == (9999.0, -9999.0, -2.0)


# ---------------------------------------------------------------------------- the switcher (.npz, .pt)


def _shipped_npz() -> dict[str, np.ndarray]:
    with np.load(WEIGHTS / "switcher.npz", allow_pickle=False) as z:
        return {k: z[k].copy() for k in z.files}


def _meta(arrays: dict[str, np.ndarray]) -> dict[str, Any]:
    return json.loads(bytes(arrays["meta_json"]).decode())


def _set_meta(arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
    arrays["meta_json"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)


def _poke(key: str, value: float) -> Callable[[dict[str, np.ndarray]], None]:
    def edit(a: dict[str, np.ndarray]) -> None:
        a[key] = a[key].copy()
        a[key].flat[3] = value
    return edit


def _reshape(key: str, shape: tuple[int, ...]) -> Callable[[dict[str, np.ndarray]], None]:
    def edit(a: dict[str, np.ndarray]) -> None:
        a[key] = np.zeros(shape, np.float32) + 0.01
    return edit


def _threshold(rule: Any) -> Callable[[dict[str, np.ndarray]], None]:
    def edit(a: dict[str, np.ndarray]) -> None:
        meta = _meta(a)
        meta["threshold"] = rule
        _set_meta(a, meta)
    return edit


def _scale_all(factor: float) -> Callable[[dict[str, np.ndarray]], None]:
    def edit(a: dict[str, np.ndarray]) -> None:
        for k in a:
            if k[0] in "wb" and k[1:].isdigit():
                a[k] = a[k].astype(np.float64) * factor  # float64 in the file: finite, but not for long
    return edit


def _drop(key: str) -> Callable[[dict[str, np.ndarray]], None]:
    def edit(a: dict[str, np.ndarray]) -> None:
        del a[key]
    return edit


SWITCHER_VALUES = [  # (case, edit of the shipped arrays, words in the error)
    ("NaN weight", _poke("w0", np.nan), "layer 0 weight"),
    ("inf bias", _poke("b1", np.inf), "layer 1 bias"),
    ("-inf weight in the last layer", _poke("w2", -np.inf), "layer 2 weight"),
    ("NaN feature mean", _poke("feature_mean", np.nan), "feature_mean"),
    ("inf feature std", _poke("feature_std", np.inf), "feature_std"),
    ("zero feature std", _poke("feature_std", 0.0), "feature_std must be positive"),
    ("negative feature std", _poke("feature_std", -1.0), "feature_std must be positive"),
    ("weights 1e150: the forward pass overflows", _scale_all(1e150), "self-test"),
    ("threshold NaN", _threshold({"thresholds": [float("nan"), 1.0], "strategies": ["min-jerk"] * 3}),
     "threshold.thresholds"),
    ("thresholds reversed", _threshold({"thresholds": [2.0, 1.0]}), "threshold.thresholds"),
    ("threshold one number", _threshold({"thresholds": [1.0]}), "threshold.thresholds"),
    ("threshold unknown strategy", _threshold({"strategies": ["min-jerk", "warp", "safe"]}), "threshold.strategies"),
    ("threshold a string", _threshold("fast"), "threshold"),
]

SWITCHER_SHAPES = [
    ("18 inputs", _reshape("w0", (64, 18)), "layer 0"),
    ("4 outputs", lambda a: (_reshape("w2", (4, 64))(a), _reshape("b2", (4,))(a)), "4 outputs"),
    ("inconsistent hidden sizes", _reshape("w1", (64, 63)), "layer 1"),
    ("bias of the wrong length", _reshape("b0", (63,)), "layer 0"),
    ("1-D weight", _reshape("w0", (64 * 17,)), "layer 0"),
    ("feature mean of 16", _reshape("feature_mean", (16,)), "feature_mean"),
    ("feature std 2-D", _reshape("feature_std", (17, 1)), "feature_std"),
    ("a layer missing", _drop("w1"), "switcher"),
    ("metadata missing", _drop("meta_json"), "corrupt"),
    ("strings for weights", lambda a: a.__setitem__("w0", np.array(["a"] * 4)), "corrupt"),
]


def _save_npz(path: Path, arrays: dict[str, np.ndarray]) -> Path:
    with path.open("wb") as fh:
        np.savez(fh, **arrays)
    return path


@pytest.mark.parametrize("case, edit, words", SWITCHER_VALUES, ids=[c[0] for c in SWITCHER_VALUES])
def test_switcher_values(tmp_path: Path, case: str, edit: Callable[[dict[str, np.ndarray]], None],
                         words: str) -> None:
    arrays = _shipped_npz()
    edit(arrays)
    path = _save_npz(tmp_path / "switcher.npz", arrays)
    with pytest.raises(ModelLoadError) as info:
        load_switcher(path)
    msg = one_line(info.value)
    assert str(path) in msg and words in msg, msg


@pytest.mark.parametrize("case, edit, words", SWITCHER_SHAPES, ids=[c[0] for c in SWITCHER_SHAPES])
def test_switcher_shapes(tmp_path: Path, case: str, edit: Callable[[dict[str, np.ndarray]], None],
                         words: str) -> None:
    arrays = _shipped_npz()
    edit(arrays)
    path = _save_npz(tmp_path / "switcher.npz", arrays)
    with pytest.raises(ModelLoadError) as info:
        load_switcher(path)
    msg = one_line(info.value)
    assert str(path) in msg and words in msg, msg


def _truncate(src: Path) -> Callable[[Path], None]:
    return lambda p: p.write_bytes(src.read_bytes()[: src.stat().st_size // 2])


def _random(p: Path) -> None:
    p.write_bytes(np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8).tobytes())


def _zip_of_junk(p: Path) -> None:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("w0.npy", b"junk")
    p.write_bytes(buf.getvalue())


DAMAGED = [  # (case, how the file is made; None: no file)
    ("missing", None),
    ("empty", lambda p: p.write_bytes(b"")),
    ("random bytes", _random),
    ("truncated", "truncate"),
    ("a directory", lambda p: p.mkdir()),
]


@pytest.mark.parametrize("suffix", [".npz", ".pt"])
@pytest.mark.parametrize("case, make", DAMAGED + [("a zip of junk", _zip_of_junk)],
                         ids=[c[0] for c in DAMAGED] + ["a zip of junk"])
def test_switcher_damaged_files(tmp_path: Path, case: str, make: Any, suffix: str) -> None:
    path = tmp_path / f"switcher{suffix}"
    if make == "truncate":
        _truncate(WEIGHTS / f"switcher{suffix}")(path)
    elif make is not None:
        make(path)
    with pytest.raises(ModelLoadError) as info:
        load_switcher(path)
    assert str(path) in one_line(info.value)


def test_switcher_pt_with_nan_weights(tmp_path: Path) -> None:
    import torch

    ckpt = torch.load(WEIGHTS / "switcher.pt", map_location="cpu", weights_only=True)
    key = next(k for k in ckpt["state_dict"] if k.endswith("weight"))
    ckpt["state_dict"][key][0, 0] = float("nan")
    path = tmp_path / "switcher.pt"
    torch.save(ckpt, path)
    with pytest.raises(ModelLoadError, match="non-finite") as info:
        load_switcher(path)
    assert str(path) in one_line(info.value)


def test_shipped_switcher_passes_its_self_test() -> None:
    w, meta = load_switcher(default_switcher_path())
    assert len(w.layers) == 3 and meta["threshold"]["strategies"]


# ---------------------------------------------------------------------------- perception (ONNX, torch)


def _onnx_with_nan(name: str) -> Callable[[Path], None]:
    def make(d: Path) -> None:
        import onnx
        from onnx import numpy_helper

        model = onnx.load(str(WEIGHTS / f"{name}.onnx"))
        init = model.graph.initializer[0]
        arr = numpy_helper.to_array(init).copy()
        arr.flat[:] = np.nan
        init.CopyFrom(numpy_helper.from_array(arr, init.name))
        onnx.save(model, str(d / f"{name}.onnx"))
    return make


def _onnx_forged(name: str, out_dim: int, axes: list[int]) -> Callable[[Path], None]:
    """A tiny graph with the shipped file's metadata: the right input, the wrong output."""
    def make(d: Path) -> None:
        import onnx
        from onnx import TensorProto, helper

        shipped = onnx.load(str(WEIGHTS / f"{name}.onnx"))
        inp = shipped.graph.input[0]
        out_name = shipped.graph.output[0].name
        node = helper.make_node("ReduceMean", [inp.name], [out_name], axes=axes, keepdims=0)
        out = helper.make_tensor_value_info(out_name, TensorProto.FLOAT, ["batch", out_dim])
        graph = helper.make_graph([node], "forged", [inp], [out])
        model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], ir_version=8)
        for prop in shipped.metadata_props:
            model.metadata_props.add(key=prop.key, value=prop.value)
        onnx.save(model, str(d / f"{name}.onnx"))
    return make


def _onnx_meta(name: str, key: str, value: str | None) -> Callable[[Path], None]:
    def make(d: Path) -> None:
        import onnx

        model = onnx.load(str(WEIGHTS / f"{name}.onnx"))
        props = {p.key: p.value for p in model.metadata_props}
        if value is None:
            props.pop(key)
        else:
            props[key] = value
        del model.metadata_props[:]
        for k, v in props.items():
            model.metadata_props.add(key=k, value=v)
        onnx.save(model, str(d / f"{name}.onnx"))
    return make


def _file(name: str, how: Callable[[Path], None] | str) -> Callable[[Path], None]:
    def make(d: Path) -> None:
        path = d / name
        path.unlink()
        if how == "truncate":
            _truncate(WEIGHTS / name)(path)
        elif how != "missing":
            how(path)  # type: ignore[operator]
    return make


NORM = json.dumps({"mean": [3.6, 1.6, 0.0, 0.0], "std": [1.9, 0.0, 0.4, 0.5]})
ONNX_CASES = [  # (case, edit of a copy of the shipped weights, the file named, words)
    ("DroNet NaN weights", _onnx_with_nan("dronet"), "dronet.onnx", "non-finite"),
    ("CovNet NaN weights", _onnx_with_nan("covnet"), "covnet.onnx", "non-finite"),
    ("DroNet returns 3 numbers", _onnx_forged("dronet", 3, [2, 3]), "dronet.onnx", "shape"),
    ("CovNet returns variances of 0", _onnx_forged("covnet", 4, [1]), "covnet.onnx", "variance <= 0"),
    ("DroNet truncated", _file("dronet.onnx", "truncate"), "dronet.onnx", "corrupt"),
    ("CovNet random bytes", _file("covnet.onnx", _random), "covnet.onnx", "corrupt"),
    ("DroNet empty", _file("dronet.onnx", lambda p: p.write_bytes(b"")), "dronet.onnx", "corrupt"),
    ("CovNet missing", _file("covnet.onnx", "missing"), "covnet.onnx", "no such"),
    ("DroNet a directory", _file("dronet.onnx", lambda p: p.mkdir()), "dronet.onnx", "no such"),
    ("pose std 0", _onnx_meta("dronet", "uds_norm", NORM), "dronet.onnx", "normalisation"),
    ("pose norm NaN", _onnx_meta("dronet", "uds_norm", '{"mean": [NaN, 0, 0, 0], "std": [1, 1, 1, 1]}'),
     "dronet.onnx", "normalisation"),
    ("pose norm not JSON", _onnx_meta("dronet", "uds_norm", "{"), "dronet.onnx", "normalisation"),
    ("pose norm missing", _onnx_meta("dronet", "uds_norm", None), "dronet.onnx", "normalisation"),
    ("pose norm of 3", _onnx_meta("dronet", "uds_norm", '{"mean": [0, 0, 0], "std": [1, 1, 1]}'),
     "dronet.onnx", "normalisation"),
    ("another version", _onnx_meta("covnet", "uds_version", "99"), "covnet.onnx", "version"),
]


@pytest.fixture
def weights_copy(tmp_path: Path) -> Path:
    d = tmp_path / "weights"
    d.mkdir()
    for name in ("dronet.onnx", "covnet.onnx", "switcher.npz"):
        shutil.copy(WEIGHTS / name, d / name)
    return d


@pytest.mark.slow
@pytest.mark.parametrize("case, edit, bad, words", ONNX_CASES, ids=[c[0] for c in ONNX_CASES])
def test_onnx_perception_files(weights_copy: Path, case: str, edit: Callable[[Path], None], bad: str,
                               words: str) -> None:
    edit(weights_copy)
    with pytest.raises(PerceptionLoadError) as info:
        load_perception("onnx", weights_dir=weights_copy)
    msg = one_line(info.value)
    assert str(weights_copy / bad) in msg and words in msg, msg
    assert isinstance(info.value, ModelLoadError)


def _torch_copy(d: Path, poison: str | None) -> None:
    """dronet.pt + covnet.pt in d, with NaN in the first weight of `poison` (the pairing hash kept right)."""
    import torch

    for name in ("dronet", "covnet"):
        ckpt = torch.load(WEIGHTS / f"{name}.pt", map_location="cpu", weights_only=True)
        if name == poison:
            key = next(k for k in ckpt["state_dict"] if k.endswith("weight"))
            ckpt["state_dict"][key].view(-1)[0] = float("nan")
        if name == "covnet":
            ckpt["dronet_sha256"] = hashlib.sha256((d / "dronet.pt").read_bytes()).hexdigest()
        torch.save(ckpt, d / f"{name}.pt")


@pytest.mark.parametrize("poison", ["dronet", "covnet"])
def test_torch_perception_with_nan_weights(tmp_path: Path, poison: str) -> None:
    _torch_copy(tmp_path, poison)
    with pytest.raises(PerceptionLoadError, match="non-finite") as info:
        load_perception("torch", weights_dir=tmp_path)
    assert str(tmp_path / f"{poison}.pt") in one_line(info.value)


@pytest.mark.parametrize("case, make", DAMAGED, ids=[c[0] for c in DAMAGED])
def test_torch_perception_damaged_files(tmp_path: Path, case: str, make: Any) -> None:
    shutil.copy(WEIGHTS / "covnet.pt", tmp_path / "covnet.pt")
    path = tmp_path / "dronet.pt"
    if make == "truncate":
        _truncate(WEIGHTS / "dronet.pt")(path)
    elif make is not None:
        make(path)
    with pytest.raises(PerceptionLoadError) as info:
        load_perception("torch", weights_dir=tmp_path)
    assert str(path) in one_line(info.value)


# ---------------------------------------------------------------------------- where the weights come from


def test_defaults_resolve_from_the_package_not_the_working_directory(tmp_path: Path,
                                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert DEFAULT_WEIGHTS.is_absolute() and DEFAULT_WEIGHTS == WEIGHTS
    assert default_switcher_path() == WEIGHTS / "switcher.npz"
    assert default_paths("onnx") == (WEIGHTS / "dronet.onnx", WEIGHTS / "covnet.onnx")
    load_switcher(default_switcher_path())
    perception = load_perception("onnx", threads=1)
    assert perception.meta.dronet_sha256


def test_weights_dir_selects_another_set(weights_copy: Path) -> None:
    assert default_switcher_path(weights_copy) == weights_copy / "switcher.npz"
    assert default_paths("torch", weights_copy) == (weights_copy / "dronet.pt", weights_copy / "covnet.pt")
    load_switcher(default_switcher_path(weights_copy))
    load_perception("onnx", weights_dir=weights_copy, threads=1)
    (weights_copy / "dronet.onnx").unlink()
    with pytest.raises(PerceptionLoadError, match="no such ONNX file") as info:
        load_perception("onnx", weights_dir=weights_copy)
    assert str(weights_copy / "dronet.onnx") in one_line(info.value)


@pytest.mark.parametrize("threads", [0, -1, 1000, 1.5, True])
def test_perception_threads_out_of_range(threads: Any) -> None:
    with pytest.raises(PerceptionLoadError, match="threads"):
        load_perception("onnx", threads=threads)
