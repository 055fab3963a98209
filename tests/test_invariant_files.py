"""Invariant files that cannot lie (issue 26, the invariant-file rows): one row, one test.

Every bad file is one line on stderr naming the file and the field, exit 2, no traceback, and nothing written; an
edited set is refused or re-verified, never used as invariant."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import ROBOT_MAZE

from rrtguard.boxes import Box
from rrtguard.control import invariant_file as invf
from rrtguard.control.guard import SafetyGuard
from rrtguard.control.invariant import InvariantSet
from rrtguard.model import double_integrator_net

X = Box([0.0, -1.2], [4.0, 1.2])
U = Box([-1.0], [1.0])
POST = Box([1.8, -0.3], [2.2, 0.3])
EPS_X, EPS_U, EPS_Y = np.array([0.002, 0.002]), np.array([0.02]), np.array([0.005, 0.01])
NET = double_integrator_net()


def run_cli(*args, cwd=None):
    p = subprocess.run([sys.executable, "-m", "rrtguard.cli", "--quiet", *map(str, args)], capture_output=True,
                       text=True, cwd=cwd)
    return p.returncode, p.stdout, p.stderr


def one_line(stderr: str, *needles: str) -> None:
    assert "Traceback" not in stderr, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    for n in needles:
        assert n in lines[0], (n, lines[0])


@pytest.fixture(scope="module")
def C() -> InvariantSet:
    return InvariantSet.compute(NET, X, U, EPS_X, EPS_U, EPS_Y, [POST], cells=(64, 32), controls=9,
                                progress=False)


def rewrite(src: Path, dst: Path, digests: bool, **changes) -> Path:
    """A copy of an invariant file with some arrays changed; ``digests``: recompute them (a forger would)."""
    with np.load(src, allow_pickle=False) as z:
        a = {k: z[k] for k in z.files}
    a.update(changes)
    if digests:
        per, whole = invf._digests(a)
        a["digests"] = np.array([f"{k}={per[k]}" for k in invf._digested(a)])
        a["digest"] = np.array(whole)
    np.savez(dst, **a)
    return dst


def flip_in(C: InvariantSet) -> np.ndarray:
    """C's membership with the removed fast cells next to the right wall put back."""
    lo, _ = C.cells.bounds()
    alive = C.alive.copy()
    alive[~C.alive & (lo[:, 0] > 3.5) & (lo[:, 1] > 0.6)] = True
    assert alive.sum() > C.alive.sum()
    return alive


# -- row 1: removed cells flipped back into C ---------------------------------------------------------------
def test_a_flipped_file_is_refused_at_load_naming_the_field(C, tmp_path):
    C.save(tmp_path / "c.npz")
    bad = rewrite(tmp_path / "c.npz", tmp_path / "bad.npz", digests=False, alive=flip_in(C))
    with pytest.raises(ValueError, match=r"bad.npz: not a valid invariant file \(field alive: its contents do not"):
        InvariantSet.load(bad)


def test_a_forged_file_with_new_digests_is_reverified_and_refused(C, tmp_path):
    """The forger recomputes the digests (they are no signature): the first use re-checks the set and refuses it,
    so no guard is ever built on it -- the tampered-set rollout ends in a refusal, never in infeasible steps."""
    C.save(tmp_path / "c.npz")
    wit = np.where(flip_in(C)[:, None] & (C.seq < 0), 0, C.seq)   # give the new cells a witness step
    wlen = np.where(flip_in(C), np.maximum(C.wlen, 1), C.wlen).astype(np.int8)
    forged = rewrite(tmp_path / "c.npz", tmp_path / "forged.npz", digests=True, alive=flip_in(C), seq=wit,
                     wlen=wlen)
    D = InvariantSet.load(forged)        # loads: the digests match
    assert D.n_cells > C.n_cells and len(D.verify(NET, U, EPS_X, EPS_U, [POST])) > 0
    with pytest.raises(ValueError, match="fails its re-check"):
        SafetyGuard(NET, X, U, EPS_X, EPS_U, [POST], invariant=D)
    with pytest.raises(ValueError, match="fails its re-check"):
        D.check_matches("here", NET, X, U, EPS_X, EPS_U, obstacles=[POST])


def test_a_forged_map_set_is_refused_by_plan_and_track_and_recomputed_by_invariant(tmp_path):
    out = tmp_path / "c.npz"
    assert run_cli("invariant", ROBOT_MAZE, "--out", out, "--cells", 24, "--controls", 3, "--steps", 1)[0] == 0
    D = InvariantSet.load(out)
    alive = np.ones_like(D.alive)      # every free cell "in C", fingerprint and digests consistent
    wlen = np.maximum(D.wlen, 1).astype(np.int8)
    seq = np.where(D.seq < 0, 0, D.seq)
    rewrite(out, out, digests=True, alive=alive, seq=seq, wlen=wlen)
    m = tmp_path / "m.toml"
    m.write_text(ROBOT_MAZE.read_text() + '\n[guard]\ninvariant = "c.npz"\n')
    code, _, stderr = run_cli("plan-and-track", m, "--out", tmp_path / "run")
    assert code == 2
    one_line(stderr, "c.npz", "fails its re-check")
    assert not (tmp_path / "run").exists()
    code, stdout, _ = run_cli("invariant", ROBOT_MAZE, "--out", out, "--cells", 24, "--controls", 3, "--steps", 1)
    assert code == 0 and "reused" not in stdout          # recomputed, not trusted
    assert InvariantSet.load(out).n_cells < alive.sum()


# -- row 2: a set for other obstacles through the Python API ---------------------------------------------------
def test_a_set_for_other_obstacles_is_refused_naming_obstacles(C):
    other = [Box([1.0, -0.3], [1.4, 0.3])]
    with pytest.raises(ValueError, match="another obstacles"):
        C.check_matches("SafetyGuard: invariant", NET, X, U, EPS_X, EPS_U, obstacles=other)
    with pytest.raises(ValueError, match="another obstacles"):
        C.guard_obstacles("SafetyGuard: invariant", NET, X, U, EPS_X, EPS_U, obstacles=other)
    C.guard_obstacles("SafetyGuard: invariant", NET, X, U, EPS_X, EPS_U, obstacles=[POST])   # the right ones
    C.check_matches("x", NET, X, U, EPS_X, EPS_U, obstacles=[POST, POST])                    # order, repeats


# -- rows 3 and 4: malformed files, at load and through plan-and-track -------------------------------------
def _bad_files(C, folder: Path) -> list[tuple[Path, str]]:
    C.save(folder / "good.npz")
    good = folder / "good.npz"
    (folder / "empty.npz").write_bytes(b"")
    (folder / "trunc.npz").write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    huge = folder / "huge.npz"   # a header claiming 10^15 entries
    import zipfile

    hdr = {"descr": "|b1", "fortran_order": False, "shape": (10**15,)}
    with zipfile.ZipFile(huge, "w") as zf, np.load(good) as z:
        for k in z.files:
            if k != "alive":
                with zf.open(f"{k}.npy", "w") as f:
                    np.lib.format.write_array(f, z[k])
        with zf.open("alive.npy", "w") as f:
            np.lib.format.write_array_header_1_0(f, hdr)
    cases = [(folder / "empty.npz", "the file is empty"), (folder / "trunc.npz", "not a zip archive"),
             (huge, "field alive: claims shape (1000000000000000,)")]
    n = C.n_leaves
    for name, field, value, digests in (
            ("nomask", "alive", np.zeros(0, bool), True),
            ("sep0", "separation", np.float64(0.0), True), ("sepneg", "separation", np.float64(-1.0), True),
            ("sepnan", "separation", np.float64(np.nan), True),
            ("xnan", "x_lower", np.r_[np.nan, C.state_box.lower[1:]], True),
            ("xswap", "x_lower", C.state_box.upper + 1.0, True),
            ("epsy", "eps_y", C.eps_y * 0.5, False),
            ("seq", "seq", np.full(C.seq.shape, 10**4, np.int32), True)):
        rewrite(good, folder / f"{name}.npz", digests, **{field: value})
        cases.append((folder / f"{name}.npz", f"field {field}" if name != "nomask" else "field alive: shape (0,)"))
    assert n > 0
    return cases


def test_malformed_files_are_one_value_error_naming_the_field(C, tmp_path):
    for path, needle in _bad_files(C, tmp_path):
        with pytest.raises(ValueError) as e:
            InvariantSet.load(path)
        msg = str(e.value)
        assert msg.startswith(f"{path}: not a valid invariant file") and needle in msg, msg
        assert "\n" not in msg


def test_malformed_files_in_a_map_are_exit_2_and_nothing_written(tmp_path):
    base = tmp_path / "base.npz"
    assert run_cli("invariant", ROBOT_MAZE, "--out", base, "--cells", 12, "--controls", 3, "--steps", 1)[0] == 0
    D = InvariantSet.load(base)
    folder = tmp_path / "f"
    folder.mkdir()
    for path, needle in _bad_files(D, folder):
        m = tmp_path / f"{path.stem}.toml"
        m.write_text(ROBOT_MAZE.read_text() + f'\n[guard]\ninvariant = "f/{path.name}"\n')
        code, _, stderr = run_cli("plan-and-track", m, "--out", tmp_path / f"run_{path.stem}")
        assert code == 2, (path, stderr)
        one_line(stderr, path.name, needle)
        assert not (tmp_path / f"run_{path.stem}").exists()


# -- row 5: budgets ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("flags, needle", [(["--cells", "100000"], "--cells"),
                                           (["--controls", "1000000"], "--controls"),
                                           (["--cells", "400", "--levels", "6"], "--cells / --levels")])
def test_budgets_are_refused_at_once_naming_the_flag(tmp_path, flags, needle):
    import time

    t0 = time.perf_counter()
    code, _, stderr = run_cli("invariant", ROBOT_MAZE, "--out", tmp_path / "c.npz", *flags)
    assert code == 2 and time.perf_counter() - t0 < 30
    one_line(stderr, needle)
    assert not (tmp_path / "c.npz").exists()


def test_a_six_state_system_at_default_cells_fits_the_budget(tmp_path):
    """The default grid of a 6-state system (a 3-D double integrator) is within the memory budget, and 40 cells a
    dimension is refused with the estimate."""
    from rrtguard.control.invariant import MAX_BYTES
    from rrtguard.control.invariant_compute import estimate
    from rrtguard.control.invariant_defaults import default_cells, default_controls, default_levels

    m = _six_state_map(tmp_path)
    from rrtguard.systems import load_scenario, make_platform

    sc = load_scenario(m)
    p = make_platform(sc)
    cells = default_cells(p.model, sc.state_box, sc.control_box)
    ctl = default_controls(p.model, sc.state_box, sc.control_box, cells)
    need = estimate(6, cells, default_levels(6), int(np.prod(ctl)), 2_000_000)
    assert need["bytes"] < MAX_BYTES and int(np.prod(cells)) <= 2_000_000
    code, _, stderr = run_cli("invariant", m, "--out", tmp_path / "c.npz", "--cells", 40)
    assert code == 2
    one_line(stderr, "--cells", "4,096,000,000 cells")


def _six_state_map(folder: Path) -> Path:
    """A 3-D double integrator (x = p, v in R^3, u = a), exact net as the 1-D one per axis."""
    from rrtguard.model import double_integrator_axes

    net = double_integrator_axes(3, dt=0.1, v_max=1.0)
    net.save(folder / "di6.npz")
    (folder / "di6.toml").write_text(
        'system = "custom"\n[model]\nfile = "di6.npz"\nplane = [0, 1]\n[bounds]\n'
        "state_lower = [0, 0, 0, -1, -1, -1]\nstate_upper = [6, 6, 6, 1, 1, 1]\n"
        "control_lower = [-1, -1, -1]\ncontrol_upper = [1, 1, 1]\n[uncertainty]\n"
        "eps_x = [0.002, 0.002, 0.002, 0.002, 0.002, 0.002]\neps_y = [0.005, 0.005, 0.005, 0.005, 0.005, 0.005]\n"
        "eps_u = [0.01, 0.01, 0.01]\n[task]\nstart = [1, 1, 1, 0, 0, 0]\ngoal = [5, 5]\n")
    return folder / "di6.toml"


# -- row 6: concurrent saves -------------------------------------------------------------------------------
def test_four_processes_saving_one_path(C, tmp_path):
    C.save(tmp_path / "src.npz")
    script = (f"import sys\nfrom rrtguard.control.invariant import InvariantSet\n"
              f"C = InvariantSet.load({str(tmp_path / 'src.npz')!r})\n"
              f"for _ in range(40):\n    C.save({str(tmp_path / 'shared.npz')!r})\n")
    procs = [subprocess.Popen([sys.executable, "-c", script], stderr=subprocess.PIPE, text=True) for _ in range(4)]
    errs = [p.communicate()[1] for p in procs]
    assert all(p.returncode == 0 for p in procs), errs
    assert InvariantSet.load(tmp_path / "shared.npz").digest() == C.digest()
    assert sorted(f.name for f in tmp_path.iterdir()) == ["shared.npz", "src.npz"]   # no temporary left behind


# -- row 7: the smaller ones -------------------------------------------------------------------------------
def test_out_must_be_an_npz_file(tmp_path):
    code, _, stderr = run_cli("invariant", ROBOT_MAZE, "--out", tmp_path / "C.png")
    assert code == 2
    one_line(stderr, "--out", "C.png", ".npz")
    assert list(tmp_path.iterdir()) == []


def test_reuse_respects_the_options(tmp_path):
    out = tmp_path / "c.npz"
    args = ("invariant", ROBOT_MAZE, "--out", out, "--cells", 12, "--steps", 1)
    assert run_cli(*args, "--controls", 3)[0] == 0
    code, stdout, _ = run_cli(*args, "--controls", 3)
    assert code == 0 and "reused" in stdout
    code, stdout, _ = run_cli(*args, "--controls", 5)
    assert code == 0 and "reused" not in stdout
    assert "controls=5,5" in InvariantSet.load(out).options


def test_invariant_never_imports_the_maps_dynamics(tmp_path):
    """The true system is code the invariant set never uses: not imported, and no --trust-code needed."""
    (tmp_path / "evil.py").write_text(f"open({str(tmp_path / 'imported')!r}, 'w').write('x')\n"
                                      "def step(x, u):\n    return x\n")
    import shutil

    shutil.copy(Path(ROBOT_MAZE).parent / "double_integrator.npz", tmp_path / "double_integrator.npz")
    text = (Path(ROBOT_MAZE).parent / "double_integrator.toml").read_text().replace(
        '# dynamics = "my_module:step"', 'dynamics = "evil:step"')
    (tmp_path / "m.toml").write_text(text)
    code, stdout, stderr = run_cli("invariant", tmp_path / "m.toml", "--out", tmp_path / "c.npz", "--cells", 8,
                                   "--steps", 1, "--controls", 3)
    assert code == 0, stderr
    assert not (tmp_path / "imported").exists()
