"""The notebooks in notebooks/ run top to bottom in a fresh kernel and show what their text promises.

Each notebook is executed with nbclient in a temporary working directory, under a deadline for the
whole notebook. A probe cell appended to the in-memory copy prints the notebook's key results as
JSON; the checks below recompute what they can (argmax of the printed Q values, update counts from
the loop's budget) and compare against documented figures (README: 2.55 m/s at 1525 rpm). The
stored .ipynb files carry no outputs: execution happens here, not in the repository.
"""

import json
import math
import time
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"
NOTEBOOK_TIMEOUT_S = 300  # whole notebook, kernel start excluded
PROBE = "PROBE "


def _execute(name: str, probe: str, cwd: Path) -> tuple[nbformat.NotebookNode, dict, str]:
    """Run notebook ``name`` plus a probe cell in ``cwd``; return the executed notebook, the probe's
    JSON and all stdout text of the notebook's own cells."""
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    n_cells = len(nb.cells)
    nb.cells.append(nbformat.v4.new_code_cell(probe))
    deadline = time.monotonic() + NOTEBOOK_TIMEOUT_S
    client = NotebookClient(nb, kernel_name="python3", resources={"metadata": {"path": str(cwd)}},
                            timeout_func=lambda cell: max(1, int(deadline - time.monotonic())))
    client.execute()  # raises CellExecutionError (with the traceback) if any cell fails
    stdout, stderr = [], []
    for cell in nb.cells[:n_cells]:
        for out in cell.get("outputs", []):
            assert out.output_type != "error", f"{name}: {out.ename}: {out.evalue}"
            if out.output_type == "stream":
                (stdout if out.name == "stdout" else stderr).append(out.text)
    assert "Traceback" not in "".join(stderr), "".join(stderr)
    probe_out = "".join(o.text for o in nb.cells[-1].outputs if o.output_type == "stream")
    line = next(ln for ln in probe_out.splitlines() if ln.startswith(PROBE))
    return nb, json.loads(line[len(PROBE):]), "".join(stdout)


def _n_images(nb: nbformat.NotebookNode) -> int:
    return sum("image/png" in out.get("data", {}) for cell in nb.cells for out in cell.get("outputs", []))


@pytest.fixture
def repo_unchanged():
    """The notebooks directory is byte-for-byte the same after execution."""
    before = {p.name: p.read_bytes() for p in NOTEBOOKS.iterdir()}
    yield
    assert {p.name: p.read_bytes() for p in NOTEBOOKS.iterdir()} == before


def test_notebooks_are_stored_without_outputs():
    names = sorted(p.name for p in NOTEBOOKS.glob("*.ipynb"))
    assert names == ["01_compose_a_recipe.ipynb", "02_simulator_and_controllers.ipynb"]
    for name in names:
        nb = nbformat.read(NOTEBOOKS / name, as_version=4)
        nbformat.validate(nb)
        assert nb.metadata["kernelspec"]["name"] == "python3"
        for cell in nb.cells:
            if cell.cell_type == "code":
                assert cell.outputs == [] and cell.execution_count is None, f"{name} has stored outputs"
        assert "torch.set_num_threads(1)" in nb.cells[1].source


def test_simulator_notebook(tmp_path, monkeypatch, repo_unchanged):
    # environment kernels first, so "python3" is this interpreter's kernel, not a user-wide one
    monkeypatch.setenv("JUPYTER_PREFER_ENV_PATH", "1")
    probe = f'import json\nprint("{PROBE}" + json.dumps({{"table": table, "speed": steady_speed, "steps": steps}}))'
    nb, res, stdout = _execute("02_simulator_and_controllers.ipynb", probe, tmp_path)
    assert list(tmp_path.iterdir()) == []  # the notebook leaves no files behind

    # still-water speed rises with rpm and reaches the README's 2.55 m/s at full rpm
    speed = {float(k): v for k, v in res["speed"].items()}
    rpms = sorted(speed)
    assert rpms == [400.0, 800.0, 1200.0, 1525.0]
    assert all(speed[a] < speed[b] for a, b in zip(rpms, rpms[1:]))
    assert speed[1525.0] == pytest.approx(2.55, abs=0.02)

    # the comparison table is printed, with one column per controller
    assert "Controller comparison: es sea" in stdout
    header = next(ln for ln in stdout.splitlines() if ln.startswith("metric"))
    assert header.split()[1:] == ["s_surface", "pid", "smc"]
    table = res["table"]
    assert set(table) == {"s_surface", "pid", "smc"}
    for name, row in table.items():
        assert math.isfinite(row["yaw settling s"]) and 0 < row["yaw settling s"] < 35.0, name
        assert all(math.isfinite(v) for v in row.values()), (name, row)
    # the printed row holds the same numbers, to 2 decimals
    printed = next(ln for ln in stdout.splitlines() if ln.startswith("rudder TV rad")).split()[3:]
    assert [float(v) for v in printed] == [round(table[c]["rudder TV rad"], 2) for c in ("s_surface", "pid", "smc")]
    # what the notebook tells the reader to look for
    assert table["smc"]["rudder TV rad"] > 5 * max(table["s_surface"]["rudder TV rad"], table["pid"]["rudder TV rad"])
    assert table["smc"]["yaw settling s"] < min(table["s_surface"]["yaw settling s"], table["pid"]["yaw settling s"])
    assert table["pid"]["yaw overshoot %"] > table["s_surface"]["yaw overshoot %"]
    assert 3 * res["steps"] + 400 <= 5000  # "a few thousand physics steps"
    assert _n_images(nb) >= 2  # the speed curves and the tracking plot


def test_recipe_notebook(tmp_path, monkeypatch, repo_unchanged):
    monkeypatch.setenv("JUPYTER_PREFER_ENV_PATH", "1")
    probe = (
        "import json\n"
        f'print("{PROBE}" + json.dumps({{"counts": counts, "episodes": episodes, "frames": frames, '
        '"n_batches": n_batches, "frames_per_batch": frames_per_batch, "n_envs": base_env.n_envs, '
        '"q": q.tolist(), "chosen": chosen.tolist(), "cands": cands.tolist(), '
        '"action": one["agents", "action"][0].tolist(), "sigma": diffusion_actor.noise_scale, '
        '"same_as_factory": same_as_factory}))'
    )
    nb, res, stdout = _execute("01_compose_a_recipe.ipynb", probe, tmp_path)
    assert list(tmp_path.iterdir()) == []

    # the pieces built by hand are the factory's agent: the same weights from the same seed
    assert res["same_as_factory"] is True and "the hand-built agent equals make_agent's: True" in stdout
    # the loop ran: one update per frame after the seeding batch, actor every 2nd critic update
    n_updates = (res["n_batches"] - 1) * res["frames_per_batch"]
    assert res["frames_per_batch"] == 2 * 30  # 2 envs x 30 steps of 1 s
    assert res["frames"] == res["n_batches"] * res["frames_per_batch"]
    assert res["counts"] == {"critic": n_updates, "actor": n_updates // 2, "diffusion": n_updates}
    assert n_updates == 300
    assert f"updates: {res['counts']}" in stdout
    assert res["sigma"] == pytest.approx(0.2)  # the proposal noise decayed to its end value

    # one finished episode per env and batch, with finite metrics
    eps = res["episodes"]
    assert len(eps) == res["n_batches"] * res["n_envs"] == 12
    assert [ep["batch"] for ep in eps] == [b for b in range(res["n_batches"]) for _ in range(res["n_envs"])]
    assert all(math.isfinite(ep["return"]) and ep["sdr_mbps"] >= 0 and ep["ssn"] >= 0 for ep in eps)

    # the decision: K = 5 candidates per AUV in [-1, 1], the executed action is the best-valued one
    q, chosen, cands = res["q"], res["chosen"], res["cands"]
    assert [len(row) for row in q] == [5, 5] and len(cands[0]) == 5
    assert all(abs(v) <= 1.0 for auv in cands for c in auv for v in c)
    for a in range(2):
        best = max(range(5), key=lambda k: q[a][k])
        assert chosen[a] == best
        assert res["action"][a] == cands[a][best]
    assert stdout.count("<- chosen") == 2
    assert _n_images(nb) >= 1  # the SDR / return curves
