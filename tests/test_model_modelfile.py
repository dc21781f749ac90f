"""Model file: exact round trip, deterministic bytes, refusal of damaged or mismatched files."""

import io
import json
import zipfile

import numpy as np
import pytest

import kpiod
from kpiod.model.koopman import KoopmanModel
from kpiod.model.modelfile import ModelFileError, load_model, save_model
from kpiod.model.observables import Observables

DT = 1.0 / 25.0
Y0 = np.array([1.0, -1.0, 2.0, 0.3, 0.2, -0.1, 0.05, 0.2])


@pytest.fixture(scope="module")
def model():
    rng = np.random.default_rng(0)
    obs = Observables.fit(rng.normal(0.0, 0.3, (2000, 4)), n_rbf=5, hydro=("|u|u", "vr"), seed=4)
    nv = obs.size
    A_v = 0.9 * np.eye(nv) + 0.01 * rng.standard_normal((nv, nv))
    return KoopmanModel(
        DT, obs, A_v, 0.01 * rng.standard_normal((nv, 4)), 0.01 * rng.standard_normal(nv),
        input_convention="force_n", training_delay_s=0.0,
        metadata={"ridge": 1e-4, "data_hash": "ab" * 32, "n_samples": 2000,
                  "validation": {"open_loop": {"relift": {"u": 0.04}}}},
    )


@pytest.fixture
def saved(model, tmp_path):
    path = tmp_path / "model.npz"
    gains = np.arange(12.0).reshape(3, 4)
    save_model(path, model, extra_arrays={"kpio/n10/K": gains}, extra_meta={"kpio/n10": {"n": 10}})
    return path


def rewrite(path, edit):
    """Rewrite the zip with edit(name, bytes) -> bytes applied to each member (valid zip)."""
    with zipfile.ZipFile(path) as zf:
        members = {name: zf.read(name) for name in zf.namelist()}
    with zipfile.ZipFile(path, "w") as zf:
        for name, data in members.items():
            zf.writestr(name, edit(name, data))


def test_round_trip_is_exact(model, saved):
    loaded = load_model(saved, dt_s=DT)
    m = loaded.model
    for name in ("A_v", "B_v", "c_v"):
        assert np.array_equal(getattr(m, name), getattr(model, name))
        assert getattr(m, name).dtype == np.float64
    U = np.random.default_rng(1).uniform(-5, 5, (100, 4))
    for relift in (False, True):
        assert np.array_equal(m.rollout(Y0, U, relift), model.rollout(Y0, U, relift))
    assert m.metadata == model.metadata and m.input_convention == "force_n"
    assert np.array_equal(loaded.extra_arrays["kpio/n10/K"], np.arange(12.0).reshape(3, 4))
    assert loaded.extra_meta == {"kpio/n10": {"n": 10}}
    assert loaded.meta["kpiod_version"] == kpiod.__version__


def test_save_is_deterministic(model, saved, tmp_path):
    again = tmp_path / "again.npz"
    save_model(again, model, extra_arrays={"kpio/n10/K": np.arange(12.0).reshape(3, 4)},
               extra_meta={"kpio/n10": {"n": 10}})
    assert again.read_bytes() == saved.read_bytes()


def test_file_is_a_plain_npz(saved):
    with np.load(saved, allow_pickle=False) as f:
        assert {"A_v", "B_v", "c_v", "meta", "extra/kpio/n10/K"} <= set(f.files)
        meta = json.loads(f["meta"].tobytes())
    assert meta["format"] == "kpiod-model" and meta["dt_s"] == DT


def test_truncated_file_is_refused(saved):
    data = saved.read_bytes()
    saved.write_bytes(data[: len(data) // 2])
    with pytest.raises(ModelFileError, match=rf"{saved}.*truncated or corrupted"):
        load_model(saved)


def test_a_byte_changed_inside_an_array_is_refused(model, saved):
    data = bytearray(saved.read_bytes())
    at = data.find(model.A_v.tobytes())
    assert at > 0
    data[at + 100] ^= 0x01
    saved.write_bytes(bytes(data))
    with pytest.raises(ModelFileError, match=str(saved)):
        load_model(saved)


def test_an_edited_array_with_a_valid_zip_fails_the_digest(saved):
    def edit(name, data):
        if name != "A_v.npy":
            return data
        a = np.lib.format.read_array(io.BytesIO(data))
        a[0, 0] += 1e-12
        buf = io.BytesIO()
        np.lib.format.write_array(buf, a)
        return buf.getvalue()

    rewrite(saved, edit)
    with pytest.raises(ModelFileError, match=rf"{saved}: integrity digest mismatch"):
        load_model(saved)


def test_edited_meta_fails_the_digest(saved):
    def edit(name, data):
        if name != "meta.npy":
            return data
        meta = json.loads(np.lib.format.read_array(io.BytesIO(data)).tobytes())
        meta["metadata"]["ridge"] = 0.5
        buf = io.BytesIO()
        np.lib.format.write_array(buf, np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8))
        return buf.getvalue()

    rewrite(saved, edit)
    with pytest.raises(ModelFileError, match="integrity digest mismatch"):
        load_model(saved)


def test_dt_mismatch_is_refused_stating_both(saved):
    with pytest.raises(ModelFileError, match=r"Δt 0\.04 s differs from the requested 0\.05 s"):
        load_model(saved, dt_s=0.05)
    assert load_model(saved, dt_s=DT + 1e-12).model.dt_s == DT


def test_input_convention_and_delay_mismatch_are_refused(saved):
    with pytest.raises(ModelFileError, match="input convention 'force_n'.*'stick'"):
        load_model(saved, input_convention="stick")
    with pytest.raises(ModelFileError, match="training delay"):
        load_model(saved, training_delay_s=2.0)


def test_missing_or_foreign_files_are_refused(tmp_path):
    with pytest.raises(ModelFileError, match="no such model file"):
        load_model(tmp_path / "absent.npz")
    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, x=np.zeros(3))
    with pytest.raises(ModelFileError, match="no 'meta' entry"):
        load_model(foreign)


def test_unserialisable_metadata_is_refused_at_save(model, tmp_path):
    bad = KoopmanModel(DT, model.observables, model.A_v, model.B_v, model.c_v,
                       metadata={"when": object()})
    with pytest.raises(ValueError, match="JSON"):
        save_model(tmp_path / "bad.npz", bad)
    with pytest.raises(ValueError, match="extra array name"):
        save_model(tmp_path / "bad.npz", model, extra_arrays={"../K": np.zeros(2)})
