"""The compiled passes of the text formats (brdffit/_io/_table.py, _angles.py): they give
the line-by-line passes' results bit for bit, decline whatever those would treat
differently (so the errors stay theirs), and round-trip float64 exactly."""

import numpy as np
import pytest

import brdffit as bf
from brdffit._geometry import direction_to_spherical_portable, spherical_to_direction_np
from brdffit._io import _angles, _table, alta, astm, blacklab, native, pabopto
from brdffit._io._angles import spherical_angles
from brdffit._io._common import HandOver
from tests.helpers import REAL_DATA

ROWS = 3000  # enough rows for several blocks of the blocked passes below
BLOCKS_ROWS = 3 * _table.BLOCK + 5  # odd length: a partial last block


@pytest.fixture(autouse=True)
def compiled_for_small_files(monkeypatch):
    """The compiled passes start at 1 MB / 20 000 rows; here they run on small files."""
    for mod, name in ((native, "FAST_MIN_BYTES"), (astm, "FAST_MIN_BYTES"),
                      (_table, "FAST_MIN_BYTES"), (_table, "FAST_MIN_ROWS"),
                      (_angles, "FAST_MIN_ROWS")):  # fmt: skip
        monkeypatch.setattr(mod, name, 0)


def _bits_equal(a, b) -> bool:
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return a.shape == b.shape and np.array_equal(a.view(np.uint64), b.view(np.uint64))


def _hemisphere(rng, n):
    cos_t = rng.uniform(0.05, 1.0, n)
    phi = rng.uniform(-np.pi, np.pi, n)
    s = np.sqrt(1 - cos_t**2)
    return np.stack([s * np.cos(phi), s * np.sin(phi), cos_t], axis=-1)


def _measurement(n=ROWS, channels=("r", "g", "b"), sigma=True, masked=True, seed=0):
    rng = np.random.default_rng(seed)
    c = len(channels)
    # values over many decades (1e-9 … 1e3): exponent and fixed notation both written
    values = 10.0 ** rng.uniform(-9, 3, (n, c))
    mask = np.ones((n, c), bool)
    if masked:
        mask[rng.integers(0, n, n // 10), rng.integers(0, c, n // 10)] = False
    return bf.Measurement(
        wi=_hemisphere(rng, n),
        wo=_hemisphere(rng, n),
        values=values,
        sigma=0.05 * values if sigma else None,
        mask=mask,
        channels=channels,
        metadata={"note": "a, b \"quoted\"", "comments": ["one", "two"]},
    )


def _same_measurement(a: bf.Measurement, b: bf.Measurement) -> None:
    for name in ("wi", "wo", "values", "mask", "lines"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape and np.array_equal(x, y, equal_nan=True), name
    if a.sigma is None:
        assert b.sigma is None
    else:
        assert np.array_equal(a.sigma, b.sigma, equal_nan=True)
    assert a.channels == b.channels
    assert {**a.metadata, "source": None} == {**b.metadata, "source": None}


@pytest.fixture
def slow_only(monkeypatch):
    """Turn every compiled pass off: the readers fall back to their line-by-line passes."""
    monkeypatch.setattr(native, "_read_fast", lambda p: None)
    monkeypatch.setattr(astm, "_read_fast", lambda p: None)
    for mod in (alta, pabopto, blacklab):
        monkeypatch.setattr(mod, "parse_rows", lambda rows, k: None)


@pytest.fixture
def fast_used(monkeypatch):
    """Count the comma-separated compiled pass's accepted reads."""
    calls = []
    real = _table.read_csv_columns

    def spy(*args, **kwargs):
        out = real(*args, **kwargs)
        calls.append(out is not None)
        return out

    monkeypatch.setattr(native, "read_csv_columns", spy)
    monkeypatch.setattr(astm, "read_csv_columns", spy)
    return calls


# -- the same results as the line-by-line passes ------------------------------------------
@pytest.mark.parametrize("fmt", ["csv", "astm", "alta"])
def test_fast_read_is_the_line_by_line_read(tmp_path, fmt, monkeypatch, fast_used):
    m = _measurement(masked=fmt == "csv", sigma=fmt != "astm")
    path = tmp_path / f"m.{fmt}"
    bf.write_measurement(path, m, fmt)
    fast = bf.read_measurement(path)
    if fmt != "alta":
        assert fast_used == [True]
    monkeypatch.setattr(native, "_read_fast", lambda p: None)
    monkeypatch.setattr(astm, "_read_fast", lambda p: None)
    monkeypatch.setattr(alta, "parse_rows", lambda rows, k: None)
    _same_measurement(fast, bf.read_measurement(path))


def test_round_trip_is_exact_over_the_float64_range(tmp_path):
    rng = np.random.default_rng(1)
    bits = rng.integers(0x0010_0000_0000_0000, 0x7FEF_FFFF_FFFF_FFFF, ROWS, dtype=np.uint64)
    values = bits.view(np.float64)[:, None]  # positive normal floats, every exponent
    m = bf.Measurement(wi=_hemisphere(rng, ROWS), wo=_hemisphere(rng, ROWS), values=values)
    for fmt in ("csv", "astm", "alta"):
        path = tmp_path / f"r.{fmt}"
        bf.write_measurement(path, m, fmt)
        back = bf.read_measurement(path)
        assert _bits_equal(back.values, m.values), fmt
    assert _bits_equal(bf.read_measurement(tmp_path / "r.alta").wi, m.wi)  # stored as is


@pytest.mark.parametrize(
    "name, reader",
    [
        ("cornell/cayman.astm", bf.read_astm),
        ("pab-opto/golden_paper.txt", bf.read_pabopto),
        ("blacklab/spectralon_S7_vnir.txt", bf.read_blacklab),
        ("alta/retro-gray-tape.dat", bf.read_alta),
    ],
)
def test_real_files_read_the_same_by_both_passes(name, reader, request):
    path = REAL_DATA / name
    if not path.exists():
        pytest.skip(f"{path} not present")
    fast = reader(path)
    request.getfixturevalue("slow_only")
    _same_measurement(fast, reader(path))


# -- declining: the errors stay the line-by-line pass's -------------------------------------
HEAD = "# brdffit measurement\n# channels: [\"brdf\"]\ntheta_i,phi_i,theta_o,phi_o,brdf\n"
GOOD = "30.0,0.0,30.0,180.0,0.1\n"


@pytest.mark.parametrize(
    "body, message",
    [
        (GOOD + "30.0,0.0,30.0\n", r"line 5: 3 fields, expected 5"),  # short row
        (GOOD + "30.0,0.0,30.0,180.0,,\n", r"line 5: 6 fields, expected 5"),
        (GOOD + "30.0,0.0,30.0,180.0,nan\n", r"line 5: column brdf: 'nan' is not a finite"),
        (GOOD + "30.0,0.0,30.0,180.0,1e999\n", r"line 5: column brdf: '1e999' is not a finite"),
        (GOOD + '30.0,0.0,30.0,180.0,"0.1"\n', r"line 5: column brdf: '\"0.1\"' is not a numb"),
        (GOOD + "30.0,0.0,30.0,180.0,0x1\n", r"line 5: column brdf: '0x1' is not a number"),
        (GOOD + ",0.0,30.0,180.0,0.1\n", r"line 5: column theta_i is empty"),
        (GOOD + "95.0,0.0,30.0,180.0,0.1\n", r"line 5: theta_i = 95.0 is out of range"),
        (GOOD + "30.0,0.0,30.0,180.0,-0.1\n", r"line 5: column brdf: negative BRDF value"),
    ],
)
def test_bad_rows_give_the_line_by_line_errors(tmp_path, body, message, request):
    path = tmp_path / "bad.csv"
    path.write_text(HEAD + body)
    with pytest.raises(bf.FormatError, match=message) as fast:
        bf.read_measurement(path)
    request.getfixturevalue("slow_only")
    with pytest.raises(bf.FormatError) as slow:
        bf.read_measurement(path)
    assert str(fast.value) == str(slow.value)


@pytest.mark.parametrize(
    "text",
    [
        HEAD + GOOD + "\n" + GOOD,  # a blank line among the rows
        HEAD + GOOD + "# a comment\n" + GOOD,  # a comment line among the rows
        HEAD + GOOD + "30.0,0.0,30.0,180.0,0.1  \n",  # trailing spaces
        (HEAD + GOOD + GOOD).replace("\n", "\r"),  # CR-only line ends
        HEAD + GOOD + "30.0,0.0,30.0,180.0,\n" + "30.0,0.0,30.0\n",  # empty field + short row
    ],
    ids=["blank", "comment", "trailing-space", "cr", "empty-and-short"],
)
def test_what_the_fast_pass_declines_reads_as_before(tmp_path, text, slow_only, monkeypatch):
    path = tmp_path / "v.csv"
    path.write_bytes(text.encode())
    try:
        expected = bf.read_measurement(path)
    except bf.FormatError as e:
        expected = str(e)
    monkeypatch.undo()
    assert _table.read_csv_columns(path, 3, 5, allow_empty=True) is None
    try:
        got = bf.read_measurement(path)
    except bf.FormatError as e:
        assert str(e) == expected
    else:
        _same_measurement(got, expected)


def test_empty_fields_are_masked_by_the_fast_pass(tmp_path, fast_used):
    path = tmp_path / "e.csv"
    path.write_text(
        "theta_i,phi_i,theta_o,phi_o,brdf_r,brdf_g\n"
        "30,0,30,180,0.1,\n"
        "30,0,40,180,,0.2\n"
        "30,0,50,180,0.3,0.4\r\n"
    )
    m = bf.read_measurement(path)
    assert fast_used == [True]
    assert m.mask.tolist() == [[True, False], [False, True], [True, True]]
    assert m.lines.tolist() == [2, 3, 4]


def test_astm_row_count_is_checked_on_the_fast_pass(tmp_path):
    m = _measurement(n=50, channels=("R", "G", "B"), sigma=False, masked=False)
    path = tmp_path / "t.astm"
    bf.write_measurement(path, m)
    text = path.read_text().replace("NUM_POINTS 50", "NUM_POINTS 51")
    path.write_text(text)
    with pytest.raises(bf.FormatError, match="NUM_POINTS is 51 but the file has 50 data rows"):
        bf.read_measurement(path)


def test_whitespace_rows_parse_alike_by_polars_and_numpy():
    rng = np.random.default_rng(5)
    x = 10.0 ** rng.uniform(-300, 300, (ROWS, 4)) * rng.choice([-1.0, 1.0], (ROWS, 4))
    rows = [[repr(v) for v in r] for r in x.tolist()]
    by_tab = _table.parse_rows(["\t".join(r) for r in rows], 4)  # polars
    by_space = _table.parse_rows([" ".join(r) for r in rows], 4)  # polars
    mixed = _table.parse_rows([" \t".join(r) for r in rows], 4)  # numpy.fromstring
    for got in (by_tab, by_space, mixed):
        assert _bits_equal(got, x)


def test_whitespace_rows_need_exactly_k_numbers_per_row():
    assert _bits_equal(_table.parse_rows(["1 2 3", "4\t5   6"], 3), [[1, 2, 3], [4, 5, 6]])
    for rows in (["1 2", "3 4 5 6"], ["1 2 x"], ["1 2 nan"], ["1 2 1e400"], ["1 2 3,"],
                 ["1 2 ٣"], ["1 2 1_0"], ["1\t2\t\"3\""], ["1\t2\tinf"], ["1  2 x"]):  # fmt: skip
        assert _table.parse_rows(rows, 3) is None, rows


# -- the numpy pieces, bit for bit ----------------------------------------------------------
@pytest.mark.parametrize("parallel_min", [1, 10**9], ids=["threads", "one-thread"])
def test_directions_are_spherical_to_direction_np(monkeypatch, parallel_min):
    monkeypatch.setattr(_table, "PARALLEL_MIN", parallel_min)
    rng = np.random.default_rng(2)
    theta, phi = rng.uniform(0, 90, BLOCKS_ROWS), rng.uniform(-360, 360, BLOCKS_ROWS)
    want = spherical_to_direction_np(np.deg2rad(theta), np.deg2rad(phi))
    assert _bits_equal(_table.directions(theta, phi, degrees=True), want)
    rad_t, rad_p = np.deg2rad(theta), np.deg2rad(phi)
    assert _bits_equal(_table.directions(rad_t, rad_p, degrees=False), want)


@pytest.mark.filterwarnings("ignore:invalid value:RuntimeWarning")  # the NaN direction
@pytest.mark.parametrize("parallel_min", [1, 10**9], ids=["threads", "one-thread"])
def test_writer_angles_are_the_portable_ones_bit_for_bit(monkeypatch, parallel_min):
    monkeypatch.setattr(_table, "PARALLEL_MIN", parallel_min)
    rng = np.random.default_rng(3)
    w = rng.normal(size=(BLOCKS_ROWS, 3))
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    special = [[0, 0, 1], [0, 0, -1], [-0.0, 0, 1], [0, -0.0, 1], [-1, -0.0, 0], [-1, 0.0, 0],
               [1e-310, 1e-310, 1], [5e-324, 0, 1], [1e-200, 3e-200, 1], [1e300, 1e300, 1],
               [np.nan, 0, 1], [np.inf, 0, 1], [0.6, 0.8, 0]]  # fmt: skip
    scaled = rng.normal(size=(500, 3)) * 10.0 ** rng.integers(-300, 300, (500, 1))
    w = np.concatenate([w, special, scaled])
    with np.errstate(invalid="ignore"):
        want_t, want_p = direction_to_spherical_portable(w)
    ((theta, phi),) = spherical_angles(w)
    for got, want in ((theta, want_t), (phi, want_p)):
        assert np.array_equal(got, want, equal_nan=True)
        assert np.array_equal(np.signbit(got), np.signbit(want))


def test_float_text_is_shortest_and_exact():
    rng = np.random.default_rng(4)
    x = rng.integers(0, 2**63, ROWS, dtype=np.uint64).view(np.float64)
    x = np.concatenate([x[np.isfinite(x)], [0.0, -0.0, 1e-5, 1e16, 5e-324, 0.1]])
    text = _table.format_rows([x], [None]).decode().splitlines()

    def digits(s: str) -> str:  # the significant digits, without sign, point and exponent
        return s.lower().split("e")[0].lstrip("-").replace(".", "").strip("0") or "0"

    # repr's shortest digits (the exponent form may differ: 0.00001 for 1e-05)
    assert [digits(t) for t in text] == [digits(repr(v)) for v in x.tolist()]
    assert _bits_equal([float(t) for t in text], x)
    assert text[-6:] == ["0.0", "-0.0", "0.00001", "1e+16", "5e-324", "0.1"]


def test_small_and_large_writes_have_the_same_digits(tmp_path, monkeypatch):
    m = _measurement(n=500)
    large, small = tmp_path / "large.csv", tmp_path / "small.csv"
    bf.write_measurement(large, m)
    monkeypatch.setattr(_table, "FAST_MIN_ROWS", 10**9)  # repr, element by element
    monkeypatch.setattr(_angles, "FAST_MIN_ROWS", 10**9)
    bf.write_measurement(small, m)
    _same_measurement(bf.read_measurement(large), bf.read_measurement(small))
    big_lines, small_lines = large.read_text().splitlines(), small.read_text().splitlines()
    assert len(big_lines) == len(small_lines)
    assert any(a != b for a, b in zip(big_lines, small_lines, strict=True))  # 1e-05 / 0.00001
    for a, b in zip(big_lines, small_lines, strict=True):
        if not a.startswith("#") and a != b:
            assert [float(x) if x else None for x in a.split(",")] == [
                float(x) if x else None for x in b.split(",")]


def test_small_files_do_not_import_polars(tmp_path, monkeypatch):
    import subprocess
    import sys

    path = tmp_path / "s.csv"
    bf.write_measurement(path, _measurement(n=50, masked=False))
    code = ("import sys, brdffit as bf; m = bf.read_measurement(sys.argv[1]); "
            "bf.write_measurement(sys.argv[1] + '.astm', m); "
            "print('polars' in sys.modules)")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True,
                         text=True, check=True)  # fmt: skip
    assert out.stdout.strip() == "False"


def test_hand_over_gives_its_array_once():
    h = HandOver(np.arange(3.0))
    assert np.asarray(h).tolist() == [0.0, 1.0, 2.0]
    with pytest.raises(RuntimeError, match="already taken"):
        np.asarray(h)
