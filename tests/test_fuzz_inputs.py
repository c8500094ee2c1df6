"""Fuzz the input parsers: seeded random corruptions of a valid TUM file and of valid intrinsics files.

Every corrupted file either parses to the right values or fails with the package's own
error type (a :class:`SpringgraphError` subclass naming the file): never another exception,
never a hang (the whole module is time-bounded).

"Right values": a TUM file is compared with an independent reference reading of the
format (8 whitespace-separated numbers a data line, ``#`` comments, finite values, strictly
increasing stamps, a unit quaternion). Plain-text intrinsics likewise. For the YAML formats
(OpenCV, Kalibr) every number the reader returns must be the original value or one written
in the corrupted file, the intrinsics must be physical, and semantics-preserving edits
(comments, line endings, trailing blanks) must give exactly the original values.
"""

from __future__ import annotations

import math
import re
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from springgraph.errors import SpringgraphError
from springgraph.formats import CameraIntrinsics, format_tum, read_intrinsics, read_trajectory, read_tum
from springgraph.lie import make_T
from springgraph.trajectory import Trajectory

DATA = Path(__file__).resolve().parent / "data"
N_CASES = 200
TIME_BUDGET_S = 10.0  # for each fuzz test, the whole loop
NASTY_TOKENS = ["nan", "NaN", "inf", "-inf", "1e999", "-1e999", "1e308", "-1e308", "1e-320", "0", "-0", "", "0x10",
                "1_0", "+.5", ".", "-", "abc", "1.2.3", "1e", "\u221e", "\u0661\u0662", "1,5", "9" * 400, "None", "~",
                "[1, 2]", "{a: 1}", "'0.5'", "!!binary AAAA", "2001-13-45", "&a 1", "*a", "%", "\t"]


# ----------------------------------------------------------------------------------------- corruptions


def _lines(data: bytes) -> list[bytes]:
    return data.split(b"\n")


def _corrupt(data: bytes, rng: np.random.Generator) -> tuple[bytes, list[str]]:
    """1-3 random corruptions of ``data``; returns the new bytes and the names of what was done."""
    done = []
    for _ in range(int(rng.integers(1, 4))):
        kind = str(rng.choice(["delete", "duplicate", "swap", "truncate", "garbage", "token", "shuffle_first",
                               "drop_token", "add_token", "blank", "crlf", "indent", "long_line", "zero_tokens"]))
        lines = _lines(data)
        i, j = (int(v) for v in rng.integers(0, len(lines), 2))
        if kind == "delete":
            del lines[i]
        elif kind == "duplicate":
            lines.insert(i, lines[i])
        elif kind == "swap":
            lines[i], lines[j] = lines[j], lines[i]
        elif kind == "truncate":
            data = data[: int(rng.integers(0, len(data) + 1))]
            done.append(kind)
            continue
        elif kind == "garbage":
            pos = int(rng.integers(0, len(data) + 1))
            junk = bytes(rng.integers(0, 256, int(rng.integers(1, 9))).astype(np.uint8))
            data = data[:pos] + junk + data[pos:]
            done.append(kind)
            continue
        elif kind in ("token", "drop_token", "add_token", "zero_tokens"):
            toks = lines[i].split(b" ")
            k = int(rng.integers(0, len(toks)))
            if kind == "token":
                toks[k] = str(rng.choice(NASTY_TOKENS)).encode()
            elif kind == "drop_token":
                del toks[k]
            elif kind == "add_token":
                toks.insert(k, str(rng.choice(["0.5", "1", "nan", "x"])).encode())
            else:
                toks = [re.sub(rb"[0-9.eE+-]+", b"0", t) for t in toks]
            lines[i] = b" ".join(toks)
        elif kind == "shuffle_first":  # shuffle the first column over the lines (the TUM timestamps)
            heads = [ln.split(b" ", 1) for ln in lines]
            firsts = [h[0] for h in heads]
            rng.shuffle(firsts)
            lines = [b" ".join([f] + h[1:]) for f, h in zip(firsts, heads)]
        elif kind == "blank":
            lines.insert(i, str(rng.choice(["", "   ", "# comment", "#", "\t"])).encode())
        elif kind == "crlf":
            data = data.replace(b"\n", b"\r\n")
            done.append(kind)
            continue
        elif kind == "indent":
            lines[i] = b"  " + lines[i] if rng.random() < 0.5 else lines[i].lstrip()
        elif kind == "long_line":
            lines.insert(i, b"1 " * int(rng.integers(100, 5000)))
        data = b"\n".join(lines)
        done.append(kind)
    return data, done


def _check_budget(t0: float) -> None:
    assert time.perf_counter() - t0 < TIME_BUDGET_S, "parsers too slow on corrupted input"


@pytest.fixture(autouse=True)
def _hard_timeout():
    """A parser that hangs on one file fails the test after 2 x the budget instead of blocking the run."""
    def hang(signum, frame):
        raise TimeoutError(f"a parser hung: more than {2 * TIME_BUDGET_S:g} s on the fuzz cases")

    if not hasattr(signal, "SIGALRM"):
        yield
        return
    old = signal.signal(signal.SIGALRM, hang)
    signal.alarm(int(2 * TIME_BUDGET_S))
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def _own_error_only(fn, path: Path, what: str):
    """``fn(path)``, or None when it raised a SpringgraphError naming the file; any other exception fails."""
    try:
        return fn(path)
    except SpringgraphError as exc:
        assert path.name in str(exc), f"{what}: error does not name the file: {exc}"
        return None
    except Exception as exc:  # noqa: BLE001 - the point of the test
        pytest.fail(f"{what}: {type(exc).__name__} instead of a SpringgraphError: {exc}")


# ----------------------------------------------------------------------------------------- TUM


def _valid_tum() -> tuple[bytes, Trajectory]:
    rng = np.random.default_rng(7)
    n = 25
    T = make_T(Rotation.from_rotvec(rng.normal(size=(n, 3))).as_matrix(), rng.normal(size=(n, 3)))
    traj = Trajectory(1.0 + 0.05 * np.arange(n), T)
    return format_tum(traj, header="timestamp tx ty tz qx qy qz qw").encode(), traj


def _reference_tum(data: bytes) -> np.ndarray | None:
    """Rows (N, 8) a TUM reader must return for ``data`` (module docstring), or None where it must fail."""
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        return None
    text = text.replace("\r\n", "\n").replace("\r", "\n")
    rows = []
    for raw in text.split("\n"):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        toks = line.split()
        if len(toks) != 8:
            return None
        try:
            vals = [float(t) for t in toks]
        except ValueError:
            return None
        if not all(math.isfinite(v) for v in vals):
            return None
        rows.append(vals)
    if not rows:
        return None
    a = np.asarray(rows)
    if np.any(np.diff(a[:, 0]) <= 0):
        return None
    with np.errstate(over="ignore"):
        norms = np.linalg.norm(a[:, 4:8], axis=1)
    if not np.all(np.isfinite(norms)) or np.any(np.abs(norms - 1.0) > 1e-2):
        return None
    return a


def _fuzzed(good: bytes, rng: np.random.Generator, tmp_path: Path, suffix: str, reader, label: str):
    """``N_CASES`` seeded corruptions of ``good``, each written to a file and read by ``reader`` (own errors
    only): yields ``(data, path, what, result or None)``; the time budget is checked after each case."""
    t0 = time.perf_counter()
    for case in range(N_CASES):
        data, done = _corrupt(good, rng)
        path = tmp_path / f"case{case:03d}{suffix}"
        path.write_bytes(data)
        what = f"{label}case {case} {done}"
        yield data, path, what, _own_error_only(reader, path, what)
        _check_budget(t0)


def test_fuzz_tum(tmp_path):
    good, _ = _valid_tum()
    assert _reference_tum(good) is not None
    rng = np.random.default_rng(20240613)
    parsed = failed = 0
    for data, path, what, got in _fuzzed(good, rng, tmp_path, ".tum", read_tum, ""):
        ref = _reference_tum(data)
        if ref is None:
            assert got is None, f"{what}: parsed a file the format rejects"
            failed += 1
        else:
            assert got is not None, f"{what}: rejected a valid file"
            np.testing.assert_array_equal(got.t, ref[:, 0], err_msg=what)
            np.testing.assert_array_equal(got.positions, ref[:, 1:4], err_msg=what)
            np.testing.assert_allclose(got.rotations, Rotation.from_quat(ref[:, 4:8]).as_matrix(), atol=1e-12,
                                       err_msg=what)
            parsed += 1
        _own_error_only(read_trajectory, path, what + " (read_trajectory)")  # sniffing must not crash either
    assert parsed > 10 and failed > 100, (parsed, failed)  # the corruptions exercise both outcomes


# ----------------------------------------------------------------------------------------- intrinsics

INTRINSICS_FILES = ["intrinsics_opencv.yaml", "camchain_kalibr.yaml", "intrinsics_plain.txt"]
_NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")


def _numbers_in(data: bytes) -> set[float]:
    text = data.decode("utf-8", errors="replace")
    out = set()
    for m in _NUMBER.finditer(text):
        try:
            out.add(float(m.group()))
        except (ValueError, OverflowError):
            pass
    return out


def _reference_plain(data: bytes) -> list[float] | None:
    """The 4 or 8 numbers of plain-text intrinsics (``fx fy cx cy [k1 k2 p1 p2]``), or None where it must fail."""
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        return None
    vals = []
    for raw in text.replace("\r\n", "\n").replace("\r", "\n").split("\n"):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        for tok in line.replace(",", " ").split():
            try:
                v = float(tok)
            except ValueError:
                return None
            if not math.isfinite(v):
                return None
            vals.append(v)
    return vals if len(vals) in (4, 8) else None


def _physical(intr: CameraIntrinsics) -> bool:
    vals = [intr.fx, intr.fy, intr.cx, intr.cy, *intr.dist]
    if not all(math.isfinite(v) for v in vals) or intr.fx <= 0 or intr.fy <= 0:
        return False
    for v in (intr.width, intr.height):
        if v is not None and (int(v) != v or v <= 0):
            return False
    return True


def _values(intr: CameraIntrinsics) -> list[float]:
    return [intr.fx, intr.fy, intr.cx, intr.cy, *map(float, intr.dist)]


@pytest.mark.parametrize("name", INTRINSICS_FILES)
def test_fuzz_intrinsics(tmp_path, name):
    good = (DATA / name).read_bytes()
    original = read_intrinsics(DATA / name)
    rng = np.random.default_rng(1000 + INTRINSICS_FILES.index(name))
    parsed = failed = 0
    for data, _, what, got in _fuzzed(good, rng, tmp_path, Path(name).suffix, read_intrinsics, f"{name} "):
        if got is None:
            failed += 1
        else:
            parsed += 1
            assert _physical(got), f"{what}: unphysical intrinsics {got}"
            allowed = _numbers_in(data) | set(_values(original)) | {0.0}
            for v in _values(got):
                assert v in allowed, f"{what}: value {v} neither original nor written in the file"
            if name.endswith(".txt"):
                ref = _reference_plain(data)
                assert ref is not None, f"{what}: parsed plain text the format rejects"
                np.testing.assert_array_equal(_values(got)[: len(ref)], ref, err_msg=what)
        if name.endswith(".txt") and got is None:
            ref = _reference_plain(data)
            assert ref is None or ref[0] <= 0 or ref[1] <= 0, f"{what}: rejected valid plain intrinsics {ref}"
    assert failed > 20 and parsed > 5, (parsed, failed)


@pytest.mark.parametrize("name", INTRINSICS_FILES)
def test_benign_edits_keep_the_intrinsics(tmp_path, name):
    """Comments, CRLF line endings and trailing blanks change nothing."""
    good = (DATA / name).read_bytes()
    original = read_intrinsics(DATA / name)
    for k, data in enumerate([good.replace(b"\n", b"\r\n"), good + b"\n# trailing comment\n",
                              b"\n".join(ln + b"   " for ln in good.split(b"\n")), b"# leading comment\n" + good]):
        if name.endswith(".yaml") and data.startswith(b"# leading") and good.startswith(b"%YAML"):
            continue  # a %YAML directive must come first
        path = tmp_path / f"benign{k}{Path(name).suffix}"
        path.write_bytes(data)
        got = read_intrinsics(path)
        assert _values(got) == _values(original) and (got.width, got.height) == (original.width, original.height)


def test_euroc_stamp_overflow_is_a_format_error(tmp_path):
    """A TUM file corrupted into a comma-separated one is read as EuRoC; an absurd stamp is a FormatError."""
    path = tmp_path / "big.csv"
    path.write_text("1e300,0,0,0,1,0,0,0\n")
    with pytest.raises(SpringgraphError, match=r"big.csv:1: .*64-bit"):
        read_trajectory(path)
