"""The Python API a user scripts: synthesize's arguments, sample rates, bytes, save."""

import io
import json
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

import gesturegen
from gesturegen import audio
from gesturegen.writers import read_keypoints

TINY = Path(__file__).parent / "fixtures" / "tiny_bundle"
SR = 16000


@pytest.fixture(scope="module")
def model():
    return gesturegen.load_model(TINY)


def _speech(seconds=2.0, sr=SR):
    rng = np.random.default_rng(0)
    t = np.arange(int(seconds * sr)) / sr
    return (0.2 * rng.standard_normal(t.size) * (1 + np.sin(2 * np.pi * 4 * t))).astype(np.float32)


def test_int_template_is_a_learned_template(model):
    wave = _speech()
    by_int, meta = model.synthesize(wave, template=3)
    by_index, _ = model.synthesize(wave, template_index=3)
    assert meta["template"]["mode"] == "index" and meta["template"]["index"] == 3
    assert np.array_equal(by_int, by_index)
    by_vector, vmeta = model.synthesize(wave, template=model.templates[3])
    assert vmeta["template"]["mode"] == "vector" and np.allclose(by_vector, by_int, atol=1e-4)
    with pytest.raises(ValueError, match="not both"):
        model.synthesize(wave, template=3, template_index=2)


def test_array_sample_rate_is_taken(model):
    at16 = _speech(2.0)
    import soxr

    at44 = soxr.resample(at16, SR, 44100)
    kp16, _ = model.synthesize(at16)
    kp44, meta = model.synthesize(at44, sample_rate=44100)
    assert abs(len(kp44) - len(kp16)) <= 1  # 2 s is 30 frames at any input rate
    assert meta["audio"]["duration"] == pytest.approx(2.0, abs=0.01)
    with pytest.raises(ValueError, match="sample_rate"):
        model.synthesize(at16, sample_rate=0)


def test_bytes_and_file_objects(model, tmp_path):
    wave = _speech(1.5)
    buf = io.BytesIO()
    sf.write(buf, wave, SR, format="WAV", subtype="FLOAT")  # exact samples
    data = buf.getvalue()
    ref, _ = model.synthesize(wave)
    from_bytes, _ = model.synthesize(data)
    assert np.array_equal(from_bytes, ref)
    path = tmp_path / "s.wav"
    path.write_bytes(data)
    with open(path, "rb") as f:
        from_file, meta = model.synthesize(f)
    assert np.array_equal(from_file, ref) and meta["audio"]["file"] == "s.wav"
    with open(path, encoding="latin-1") as f, pytest.raises(ValueError, match="binary mode"):
        model.synthesize(f)
    with pytest.raises(ValueError, match="sample_rate=.* is for arrays"):
        model.synthesize(path, sample_rate=SR)
    with pytest.raises(ValueError, match="must be a path, bytes"):
        model.synthesize(12.5)


def test_synthesize_documents_every_parameter():
    import inspect

    doc = gesturegen.load_model.__doc__ + (type(gesturegen.load_model(TINY)).synthesize.__doc__)
    params = inspect.signature(type(gesturegen.load_model(TINY)).synthesize).parameters
    for name in params:
        if name != "self":
            assert f"{name}:" in doc, name
    for key in ("fps", "canvas", "audio", "model", "template"):
        assert f'"{key}"' in doc


def test_save_every_format(model, tmp_path, capsys):
    wave = _speech(1.5)
    kp, meta = model.synthesize(wave, seed=2)
    for name in ("k.json", "k.npz", "frames"):
        gesturegen.save(tmp_path / name, kp, meta)
        back, back_meta = read_keypoints(tmp_path / name)
        assert back.shape == kp.shape and np.allclose(back, kp, atol=0.01)
    assert back_meta.get("fps") == 15.0
    mp4 = gesturegen.save(tmp_path / "k.mp4", kp, meta, audio=wave)
    from gesturegen.render import probe

    info = probe(mp4)
    assert info["num_video_frames"] == len(kp) and info["audio_codec"] == "aac"
    assert (info["width"], info["height"]) == (meta["canvas"]["width"], meta["canvas"]["height"])
    gesturegen.save("-", kp, meta)
    doc = json.loads(capsys.readouterr().out)
    assert doc["num_frames"] == len(kp) and doc["template"]["seed"] == 2
    with pytest.raises(ValueError, match="unknown output format"):
        gesturegen.save(tmp_path / "k.txt", kp, meta)


def test_readme_shows_the_api():
    readme = (Path(__file__).parents[1] / "README.md").read_text()
    assert "gesturegen.save(" in readme and "sample_rate=" in readme
    assert audio.SAMPLE_RATE == SR


def test_template_from_does_not_depend_on_the_canvas(model):
    """An example's canvas needs no option: it is rescaled by its own shoulder width."""
    kp, _ = model.synthesize(_speech(5.0), seed=1)
    big = kp.copy()
    big[..., :2] = kp[..., :2] * 1.5 + np.float32(37.0)  # the same clip on a 1920x1080 canvas
    _, small_meta = model.synthesize(_speech(1.0), template_from=kp)
    _, big_meta = model.synthesize(_speech(1.0), template_from=big)
    a, b = (np.asarray(m["template"]["vector"]) for m in (small_meta, big_meta))
    assert np.abs(a - b).max() < 1e-3 * max(1.0, np.abs(a).max())
