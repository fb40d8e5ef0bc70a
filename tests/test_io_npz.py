"""The binary .npz format (brdffit/_io/npz.py): exact round trip, detection, clear errors."""

import io
import zipfile

import numpy as np
import pytest

import brdffit as bf
from brdffit._io.npz import FORMAT_NAME, read_npz, write_npz


def _measurement(sigma=True):
    rng = np.random.default_rng(7)
    n = 200
    w = rng.normal(size=(2, n, 3))
    w[..., 2] = np.abs(w[..., 2]) + 0.1
    w /= np.linalg.norm(w, axis=-1, keepdims=True)
    values = rng.lognormal(-2, 1, (n, 3))
    mask = rng.random((n, 3)) > 0.1
    return bf.Measurement(
        wi=w[0], wo=w[1], values=values, sigma=0.1 * values if sigma else None, mask=mask,
        channels=("r", "g", "b"), metadata={"truth": {"model": "lambert"}, "x": [1.5, None]},
    )  # fmt: skip


@pytest.mark.parametrize("sigma", [True, False])
def test_round_trip_is_bit_for_bit(tmp_path, sigma):
    m = _measurement(sigma)
    path = tmp_path / "m.npz"
    bf.write_measurement(path, m)
    assert bf.detect_format(path) == "npz"
    back = bf.read_measurement(path)
    for name in ("wi", "wo", "values", "mask"):
        assert np.array_equal(getattr(back, name), getattr(m, name)), name
    assert (back.sigma is None) == (not sigma)
    if sigma:
        assert np.array_equal(back.sigma, m.sigma, equal_nan=True)
    assert back.channels == m.channels
    assert {k: v for k, v in back.metadata.items() if k != "source"} == {
        **m.metadata, "format": FORMAT_NAME}
    assert back.lines is None


def test_detected_by_content_and_converted_from_csv(tmp_path):
    m = _measurement()
    csv = tmp_path / "m.csv"
    bf.write_measurement(csv, m)
    r = bf.read_measurement(csv)
    odd = tmp_path / "m.data"
    write_npz(odd, r)
    assert bf.detect_format(odd) == "npz"
    direct, through = tmp_path / "direct.csv", tmp_path / "through.csv"
    bf.write_measurement(direct, r)
    bf.write_measurement(through, bf.read_measurement(odd))
    assert through.read_bytes() == direct.read_bytes()  # .npz in between changes nothing


def _npz(path, **members):
    with open(path, "wb") as f:
        np.savez(f, **members)
    return path


GOOD = dict(
    format=np.array(FORMAT_NAME), format_version=np.array(1), wi=np.eye(3), wo=np.eye(3)[::-1],
    values=np.ones((3, 1)), mask=np.ones((3, 1), bool), channels=np.array(["brdf"]),
    metadata=np.array("{}"),
)  # fmt: skip


@pytest.mark.parametrize(
    "change, message",
    [
        (dict(format=np.array("other")), "format 'other'; expected 'brdffit-npz'"),
        (dict(format_version=np.array(9)), "format_version 9 is newer"),
        (dict(values=np.ones(3)), r"member 'values' is float64\[3\]; expected a 2-d"),
        (dict(mask=np.ones((3, 1))), "member 'mask' is float64"),
        (dict(metadata=np.array("{")), "member 'metadata' is not JSON"),
        (dict(metadata=np.array("[]")), "not a JSON object"),
        (dict(wi=np.ones((3, 3))), "line|sample 0: wi = .* is not a unit vector"),
    ],
)
def test_bad_files_name_what_is_wrong(tmp_path, change, message):
    path = _npz(tmp_path / "bad.npz", **{**GOOD, **change})
    with pytest.raises(bf.FormatError, match=message) as e:
        read_npz(path)
    assert str(e.value).startswith(str(path))


def test_missing_member_and_not_a_zip(tmp_path):
    members = {k: v for k, v in GOOD.items() if k != "wo"}
    with pytest.raises(bf.FormatError, match="no member 'wo'"):
        read_npz(_npz(tmp_path / "a.npz", **members))
    junk = tmp_path / "b.npz"
    junk.write_bytes(b"PK\x03\x04 not really a zip")
    with pytest.raises(bf.FormatError, match="not a readable .npz file"):
        read_npz(junk)
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("format.npy", b"\x93NUMPY garbage")
    trunc = tmp_path / "c.npz"
    trunc.write_bytes(buf.getvalue())
    with pytest.raises(bf.FormatError, match="cannot be read"):
        read_npz(trunc)


def test_pickled_members_are_refused(tmp_path):
    path = _npz(tmp_path / "p.npz", **{**GOOD, "channels": np.array([{"a": 1}], dtype=object)})
    with pytest.raises(bf.FormatError, match="member 'channels' cannot be read"):
        read_npz(path)
