"""rerun recordings: files read back with rerun's own reader and compared with an unrecorded run.

Every recorded value is checked against an independent reference: a second env with the same seed
and policy run without a recorder (which also shows that recording leaves the env untouched), the
env's own episode metrics, or closed forms of the coordinate mapping (NED -> east, north, up).
"""

import math
import re
from collections import defaultdict

import numpy as np
import pytest
import rerun as rr
import rerun.blueprint as rrb
import torch
from rerun.chunk import RrdReader
from tensordict import TensorDict
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import step_mdp

from oceandiv.envs.baselines import GreedyPolicy
from oceandiv.envs.data_collection import DataCollectionConfig, DataCollectionEnv
from oceandiv.viz.rerun_log import NED_TO_VIEW, EpisodeRecorder, default_blueprint, ned_to_view, record_episode
from oceandiv.viz.rrd_figure import episode_arrays, plot_recording, read_recording

CFG = DataCollectionConfig(episode_s=20.0)
STEPS = CFG.max_steps  # 20
ROW_ID = "rerun.controls.RowId"


@pytest.fixture(autouse=True)
def strict_rerun():
    """Make rerun raise on bad archetype arguments instead of logging a warning."""
    before = rr.strict_mode()
    rr.set_strict_mode(True)
    yield
    rr.set_strict_mode(before)


def read_rrd(path):
    """(static, temporal): entity path -> merged static fields / list of rows in logging order."""
    return read_recording(path)


def by_step(rows, component):
    """step -> component value of the last row logged at that step."""
    out = {}
    for r in rows:
        if r.get(component) is not None:
            out[r["step"]] = r[component]
    return out


def view(p):
    """NED -> (east, north, up) written out by hand."""
    p = np.asarray(p, dtype=np.float64)
    return np.stack((p[..., 1], p[..., 0], -p[..., 2]), -1)


def rgb(u32):
    u = np.asarray(u32, dtype=np.uint64)
    return np.stack(((u >> 24) & 255, (u >> 16) & 255, (u >> 8) & 255), -1).astype(np.int64)


def reference_run(seed=0, steps=STEPS):
    """Run the greedy policy without a recorder, keeping what the recorder should have logged."""
    env = DataCollectionEnv(CFG, seed=seed)
    policy = GreedyPolicy(CFG)
    keep = defaultdict(list)

    def grab(td=None):
        keep["eta"].append(env.vehicles.eta[0].double().numpy().copy())
        keep["yaw_ref"].append(env.yaw_ref[0].double().numpy().copy())
        keep["depth_ref"].append(env.depth_ref[0].double().numpy().copy())
        keep["target"].append(env.target[0].numpy().copy())
        keep["hover"].append(env.hover_left[0].numpy().copy())
        keep["energy"].append(env.energy_j[0].double().numpy().copy())
        keep["buffers"].append(env.buffers[0].double().numpy().copy())
        keep["t"].append(float(env.t_s[0]))
        keep["sdr"].append(float(env.metrics["sdr_mbps"][0]))
        if td is not None:
            keep["reward"].append(td["next", "agents", "reward"][0, :, 0].double().numpy().copy())
            keep["ec"].append(float(td["next", "episode", "ec_w"][0]))
            keep["ssn"].append(float(td["next", "episode", "ssn"][0]))

    with torch.no_grad():
        td = env.reset()
        grab()
        for _ in range(steps):
            td = env.step(policy(td))
            grab(td)
            td = step_mdp(td)
    out = {k: np.array(v) for k, v in keep.items()}
    out["sensor_pos"] = env.sensor_pos[0].double().numpy()
    out["env"] = env
    return out


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    path = tmp_path_factory.mktemp("rrd") / "episode.rrd"
    env = DataCollectionEnv(CFG, seed=0)
    out = record_episode(env, GreedyPolicy(CFG), path)
    static, rows = read_rrd(out)
    return {"path": out, "static": static, "rows": rows, "env": env}


@pytest.fixture(scope="module")
def ref():
    return reference_run()


FRAME_ENTITIES = ["/world/auv/0", "/world/auv/1", "/world/paths/auv0", "/world/paths/auv1", "/world/targets",
                  "/world/sensors", "/world/current", "/plots/sdr_mbps", "/plots/yaw_rad", "/plots/depth_m"]


def test_file_holds_expected_entities_and_one_frame_per_step(recorded):
    path = recorded["path"]
    assert path.suffix == ".rrd" and path.stat().st_size > 10_000
    reader = RrdReader(path)
    recs = reader.recordings()
    assert len(recs) == 1 and recs[0].application_id == "oceandiv"
    assert len(reader.blueprints()) == 1
    entities = set(reader.store().schema().entity_paths())
    expected = {"/world", "/world/seabed", "/world/sensors", "/world/usv", "/world/auv/0", "/world/auv/1",
                "/world/auv/0/hull", "/world/auv/1/bow", "/world/paths/auv0", "/world/paths/auv1",
                "/world/targets", "/world/current", "/world/collections", "/events", "/plots/reward",
                "/plots/sdr_mbps", "/plots/power_w", "/plots/yaw_rad", "/plots/depth_m"}
    assert expected <= entities, expected - entities
    rows = recorded["rows"]
    for entity in FRAME_ENTITIES:
        steps = [r["step"] for r in rows[entity]]
        assert steps == list(range(STEPS + 1)), entity  # reset frame + one per env step, once each
        t = np.array([r["sim_time"] for r in rows[entity]]) * 1e-9
        np.testing.assert_allclose(t, np.arange(STEPS + 1) * CFG.rl_dt_s, atol=1e-4)
        assert "log_time" not in rows[entity][0]
    # reward and power need a step (a reward, an energy increment): frames 1..STEPS
    assert [r["step"] for r in rows["/plots/reward"]] == list(range(1, STEPS + 1))
    assert [r["step"] for r in rows["/plots/power_w"]] == list(range(1, STEPS + 1))


def test_static_scene_matches_env(recorded, ref):
    static = recorded["static"]
    env = ref["env"]
    assert static["/world"]["ViewCoordinates:xyz"] is not None
    mesh = static["/world/seabed"]
    verts = np.array(mesh["Mesh3D:vertex_positions"])
    assert verts.shape == (65 * 65, 3)
    assert len(mesh["Mesh3D:triangle_indices"]) == 2 * 64 * 64
    # vertex (east, north, up) = (y, x, -depth(x, y)) of the env's own seabed
    north, east = torch.tensor(verts[:, 1]), torch.tensor(verts[:, 0])
    depth = env.seabed.depth(north[None].float(), east[None].float())[0].double().numpy()
    np.testing.assert_allclose(verts[:, 2], -depth, atol=1e-3)
    assert verts[:, :2].min() == pytest.approx(0.0, abs=1e-4) and verts[:, :2].max() == pytest.approx(200.0)
    normals = np.array(mesh["Mesh3D:vertex_normals"])
    np.testing.assert_allclose(np.linalg.norm(normals, axis=-1), 1.0, atol=1e-5)
    assert (normals[:, 2] > 0).all()  # the seabed faces up
    # each interior vertex's normal is the one of the surface through its grid neighbours (central
    # differences of the logged vertices themselves, so a swapped slope would show)
    grid = verts.reshape(65, 65, 3).astype(np.float64)
    across = np.cross(grid[2:, 1:-1] - grid[:-2, 1:-1], grid[1:-1, 2:] - grid[1:-1, :-2])
    across *= np.sign(across[..., 2:3])
    across /= np.linalg.norm(across, axis=-1, keepdims=True)
    np.testing.assert_allclose(normals.reshape(65, 65, 3)[1:-1, 1:-1], across, atol=2e-3)
    np.testing.assert_allclose(np.array(static["/world/sensors"]["Points3D:positions"]), view(ref["sensor_pos"]),
                               atol=1e-4)
    np.testing.assert_allclose(static["/world/usv"]["Boxes3D:centers"], [[100.0, 100.0, 0.0]])


def test_auv_poses_paths_and_targets_match_unrecorded_run(recorded, ref):
    rows = recorded["rows"]
    eta = ref["eta"]  # [T+1, A, 6]
    for a in range(CFG.n_auv):
        tr = by_step(rows[f"/world/auv/{a}"], "Transform3D:translation")
        mats = by_step(rows[f"/world/auv/{a}"], "Transform3D:mat3x3")
        for i in range(STEPS + 1):
            np.testing.assert_allclose(tr[i][0], view(eta[i, a, :3]), atol=1e-3)
            phi, th, psi = eta[i, a, 3:6]
            flat = np.array(mats[i][0])  # column-major: the first column is the body x axis (the bow)
            bow = [math.sin(psi) * math.cos(th), math.cos(psi) * math.cos(th), math.sin(th)]
            np.testing.assert_allclose(flat[:3], bow, atol=1e-5)
            # body z (down through the keel) points down in a level attitude: third column ~ (.., .., -1)
            assert flat[8] == pytest.approx(-math.cos(phi) * math.cos(th), abs=1e-5)
        path = by_step(rows[f"/world/paths/auv{a}"], "LineStrips3D:strips")
        for i in (0, 7, STEPS):
            np.testing.assert_allclose(np.array(path[i][0]), view(eta[: i + 1, a, :3]), atol=1e-3)
    targets = by_step(rows["/world/targets"], "LineStrips3D:strips")
    for i in range(STEPS + 1):
        strips = np.array(targets[i])  # [A, 2, 3]
        np.testing.assert_allclose(strips[:, 0], view(eta[i, :, :3]), atol=1e-3)
        np.testing.assert_allclose(strips[:, 1], view(ref["sensor_pos"][ref["target"][i]]), atol=1e-3)


def test_scalars_match_unrecorded_run_and_env_metrics(recorded, ref):
    rows = recorded["rows"]
    eta, A = ref["eta"], CFG.n_auv
    yaw = by_step(rows["/plots/yaw_rad"], "Scalars:scalars")
    depth = by_step(rows["/plots/depth_m"], "Scalars:scalars")
    sdr = by_step(rows["/plots/sdr_mbps"], "Scalars:scalars")
    # the yaw without its wraps, each reference within pi of its AUV's yaw
    yaw_u = np.unwrap(eta[:, :, 5], axis=0)
    ref_u = yaw_u + np.arctan2(np.sin(ref["yaw_ref"] - eta[:, :, 5]), np.cos(ref["yaw_ref"] - eta[:, :, 5]))
    assert np.abs(ref["yaw_ref"] - eta[:, :, 5]).max() > math.pi  # a reference across +-pi from its yaw
    for i in range(STEPS + 1):
        want_yaw = np.stack((yaw_u[i], ref_u[i]), 1).reshape(-1)  # auv0, auv0 ref, auv1, ...
        want_depth = np.stack((eta[i, :, 2], ref["depth_ref"][i]), 1).reshape(-1)
        np.testing.assert_allclose(yaw[i], want_yaw, atol=1e-5)
        np.testing.assert_allclose(depth[i], want_depth, atol=1e-4)
        np.testing.assert_allclose(sdr[i], [ref["sdr"][i]], rtol=1e-6)
    reward = by_step(rows["/plots/reward"], "Scalars:scalars")
    power = by_step(rows["/plots/power_w"], "Scalars:scalars")
    for i in range(1, STEPS + 1):
        np.testing.assert_allclose(reward[i], ref["reward"][i - 1], atol=1e-5)
        dt = ref["t"][i] - ref["t"][i - 1]
        want = (ref["energy"][i] - ref["energy"][i - 1]) / dt
        np.testing.assert_allclose(power[i][:A], want, rtol=1e-4)
        assert power[i][A] == pytest.approx(ref["ec"][i - 1], rel=1e-4)  # the env's own ec_w
    assert all(w >= 15.0 - 1e-3 for p in power.values() for w in p)  # never below the hotel load
    assert sdr[STEPS][0] > 0  # the greedy policy collects within 20 s on this seed


def test_collection_events_and_sensor_colours(recorded, ref):
    rows = recorded["rows"]
    hover, target = ref["hover"], ref["target"]
    want = {(i, a, int(target[i, a])) for i in range(1, STEPS + 1) for a in range(CFG.n_auv)
            if hover[i - 1, a] == 0 and hover[i, a] > 0}
    got = set()
    for r in rows["/events"]:
        m = re.match(r"AUV (\d+) starts collecting SN (\d+)", r["TextLog:text"][0])
        assert m, r["TextLog:text"]
        got.add((r["step"], int(m.group(1)), int(m.group(2))))
    assert got == want and len(rows["/events"]) == len(want)
    assert len(want) == ref["ssn"][-1] >= 1  # one event per collection the env counted
    markers = by_step(rows["/world/collections"], "Points3D:positions")
    last = max(markers)
    np.testing.assert_allclose(np.array(markers[last]), view(ref["sensor_pos"][[sn for _, _, sn in sorted(want)]]),
                               atol=1e-4)
    colours = by_step(rows["/world/sensors"], "Points3D:colors")
    for i in (0, STEPS // 2, STEPS):
        fill = ref["buffers"][i] / CFG.buffer_capacity
        c = rgb(colours[i])
        np.testing.assert_allclose(c[:, 0], 220 * fill, atol=1.0)  # red grows with the fill
        np.testing.assert_allclose(c[:, 1], 200 * (1 - fill), atol=1.0)  # green fades
        assert (c[:, 2] == 0).all()
    for i, _, sn in want:  # a collection empties the buffer in the step it starts
        assert rgb(colours[i])[sn].tolist() == [0, 200, 0]


def test_log_candidates_writes_each_stage_and_candidate(tmp_path, gen):
    env = DataCollectionEnv(CFG, seed=1)
    path = tmp_path / "cand.rrd"
    S, K, T = 3, 5, 4
    paths = torch.randn(S, K, T, 3, generator=gen, dtype=torch.float64) * 10 + 50
    q = torch.tensor([0.1, 2.0, -1.0, 0.5, 1.9])
    q_stage = torch.tensor([[0.0, 1.0, 2.0, 3.0, 4.0], [4.0, 3.0, 2.0, 1.0, 0.0], [0.0, 0.0, 9.0, 0.0, 0.0]])
    with EpisodeRecorder(path, env) as rec:
        env.reset()
        rec.log_step(env)
        rec.log_candidates(paths, ["t=999", "t=500", "t=0"], q)
        td = env.step(TensorDict({("agents", "action"): torch.zeros(1, 2, 3)}, batch_size=[1]))
        rec.log_step(env, td)
        rec.log_candidates(paths.numpy() * 0 + 1.0, ["a", "b", "c"], q_stage, env=env, q_label="Q0")
    _, rows = read_rrd(path)
    for s in range(S):
        for k in range(K):
            rs = rows[f"/world/candidates/stage_{s + 1}/k{k}"]
            assert [r["step"] for r in rs] == [0, 1]
            np.testing.assert_allclose(np.array(rs[0]["LineStrips3D:strips"][0]), view(paths[s, k].numpy()),
                                       atol=1e-4)
            np.testing.assert_allclose(np.array(rs[1]["LineStrips3D:strips"][0]), [[1.0, 1.0, -1.0]] * T)
            label = rs[0]["LineStrips3D:labels"][0]
            assert label.startswith(["t=999", "t=500", "t=0"][s]) and f"k{k}" in label
            assert f" Q={q[k].item():.3g}" in label
            assert f" Q0={q_stage[s, k].item():.3g}" in rs[1]["LineStrips3D:labels"][0]
            assert rs[0]["LineStrips3D:radii"][0] == pytest.approx(0.5 if k == 1 else 0.2)  # argmax q = 1
            assert rs[1]["LineStrips3D:radii"][0] == pytest.approx(0.5 if k == [4, 0, 2][s] else 0.2)


def test_log_candidates_rejects_bad_shapes(tmp_path):
    env = DataCollectionEnv(CFG)
    env.reset()
    with EpisodeRecorder(tmp_path / "bad.rrd", env) as rec:
        good = np.zeros((2, 3, 4, 3))
        for bad in (np.zeros((3, 4, 3)), np.zeros((2, 3, 4, 2))):
            with pytest.raises(ValueError, match="paths must have shape"):
                rec.log_candidates(bad, ["a", "b"])
        with pytest.raises(ValueError, match="stage_labels"):
            rec.log_candidates(good, ["a"])
        with pytest.raises(ValueError, match="q_values"):
            rec.log_candidates(good, ["a", "b"], q_values=np.zeros(4))


def test_an_episode_interrupted_by_an_error_stays_a_part_file(tmp_path):
    """A recording grows at <name>.part and takes its name only on a clean close: an error mid-episode
    used to leave a truncated episode.rrd passing for a whole one."""
    env = DataCollectionEnv(CFG)
    env.reset()
    with pytest.raises(RuntimeError, match="disk full") as info:
        with EpisodeRecorder(tmp_path / "ep.rrd", env) as rec:
            rec.log_step(env)
            raise RuntimeError("disk full")
    assert not (tmp_path / "ep.rrd").exists() and (tmp_path / "ep.rrd.part").stat().st_size > 0
    assert any("ep.rrd.part (1 frames), not" in n for n in info.value.__notes__)
    with EpisodeRecorder(tmp_path / "ep.rrd", env) as rec:
        rec.log_step(env)
    assert (tmp_path / "ep.rrd").stat().st_size > 0 and not (tmp_path / "ep.rrd.part").exists()


def test_recorders_are_independent_of_each_other_and_of_the_global_stream(tmp_path):
    env = DataCollectionEnv(CFG)
    env.reset()
    one = EpisodeRecorder(tmp_path / "one.rrd", env)
    two = EpisodeRecorder(tmp_path / "two.rrd", env, blueprint=False)
    one.log_step(env)
    two.log_candidates(np.zeros((1, 2, 3, 3)), ["only in two"])
    assert rr.get_global_data_recording() is None
    one.close()
    two.close()
    one.close()  # idempotent
    _, rows_one = read_rrd(one.path)
    _, rows_two = read_rrd(two.path)
    assert "/world/auv/0" in rows_one and not any(k.startswith("/world/candidates") for k in rows_one)
    assert "/world/candidates/stage_1/k1" in rows_two and "/world/auv/0" not in rows_two
    static_two, _ = read_rrd(two.path)  # candidates before any frame still come with their scene
    assert {"/world", "/world/seabed", "/world/sensors"} <= set(static_two)
    ids = {RrdReader(p).recordings()[0].recording_id for p in (one.path, two.path)}
    assert len(ids) == 2
    assert len(RrdReader(two.path).blueprints()) == 0 and len(RrdReader(one.path).blueprints()) == 1
    with pytest.raises(RuntimeError, match="closed"):
        one.log_step(env)


def test_a_reset_inside_one_recording_raises_and_keeps_the_first_episode(tmp_path):
    env = DataCollectionEnv(CFG, seed=0)
    policy = GreedyPolicy(CFG)
    path = tmp_path / "two_episodes.rrd"
    with pytest.raises(ValueError, match="holds one episode: env 0's step went from 3 to 0"):
        with EpisodeRecorder(path, env) as rec:
            td = env.reset()
            rec.log_step(env)
            for _ in range(3):
                td = env.step(policy(td))
                rec.log_step(env, td)
                td = step_mdp(td)
            env.reset()
            rec.log_step(env)
    assert not path.exists()
    static, rows = read_rrd(path.with_name(path.name + ".part"))
    assert [len(r["LineStrips3D:strips"][0]) for r in rows["/world/paths/auv0"]] == [1, 2, 3, 4]


def test_the_yaw_plot_is_continuous_across_south(tmp_path):
    # the heading of AUV 0 is set across +-pi between frames: the plotted yaw moves by the turn, not 2 pi
    env = DataCollectionEnv(CFG, seed=0)
    policy = GreedyPolicy(CFG)
    turns = [3.1, -3.1, -3.0, 3.05]  # wrapped headings; the turns are +0.083, +0.1, -0.233 rad
    with EpisodeRecorder(tmp_path / "south.rrd", env) as rec:
        td = env.reset()
        for i, yaw in enumerate(turns):
            if i:
                td = step_mdp(env.step(policy(td)))
            env.vehicles.eta[0, 0, 5] = yaw
            env.yaw_ref[0, 0] = -3.1 if i == 0 else 3.1  # each within 0.1 rad of a heading near south
            rec.log_step(env)
    _, rows = read_rrd(tmp_path / "south.rrd")
    plotted = by_step(rows["/plots/yaw_rad"], "Scalars:scalars")
    yaw = np.array([plotted[i][0] for i in range(len(turns))])
    ref = np.array([plotted[i][1] for i in range(len(turns))])
    two_pi = 2 * math.pi
    np.testing.assert_allclose(yaw, [3.1, two_pi - 3.1, two_pi - 3.0, 3.05], atol=1e-5)
    np.testing.assert_allclose(ref, [two_pi - 3.1, 3.1, 3.1, 3.1], atol=1e-5)


def test_record_episode_steps_env_index_and_transformed_env(tmp_path):
    env = DataCollectionEnv(CFG, batch_size=(2,), seed=3)
    path = record_episode(TransformedEnv(env), GreedyPolicy(CFG), tmp_path / "sub" / "e1.rrd", steps=4, env_index=1)
    assert path.exists()
    _, rows = read_rrd(path)
    assert [r["step"] for r in rows["/world/auv/0"]] == [0, 1, 2, 3, 4]
    last = np.array(rows["/world/auv/1"][-1]["Transform3D:translation"][0])
    np.testing.assert_allclose(last, view(env.vehicles.eta[1, 1, :3].numpy()), atol=1e-3)
    assert np.abs(last - view(env.vehicles.eta[0, 1, :3].numpy())).max() > 1.0  # env 0 is elsewhere


def test_record_episode_stops_at_the_end_of_the_recorded_envs_episode(tmp_path):
    """More steps asked than the episode has: the recording ends with the episode (20 steps), with
    no frame of the next one."""
    env = DataCollectionEnv(CFG, seed=3)
    path = record_episode(env, GreedyPolicy(CFG), tmp_path / "long.rrd", steps=3 * STEPS)
    _, rows = read_rrd(path)
    assert [r["step"] for r in rows["/world/auv/0"]] == list(range(STEPS + 1))
    assert int(env.steps[0]) == STEPS  # the env was not stepped past its end


def test_bad_arguments_raise(tmp_path):
    env = DataCollectionEnv(CFG)
    env.reset()
    for kw in ({"env_index": 1}, {"env_index": -1}, {"blueprint": "yes"}, {"mesh_resolution": 1}):
        with pytest.raises(ValueError, match=next(iter(kw))):
            EpisodeRecorder(tmp_path / "x.rrd", env, **kw)
    with pytest.raises(ValueError, match="steps"):
        record_episode(env, GreedyPolicy(CFG), tmp_path / "y.rrd", steps=-1)
    with pytest.raises(ValueError, match=r"^steps must be None or an integer >= 0, got True$"):  # not 1 step
        record_episode(env, GreedyPolicy(CFG), tmp_path / "y.rrd", steps=True)
    pair = DataCollectionEnv(CFG, batch_size=(2,))
    pair.reset()
    with pytest.raises(ValueError, match=r"^env_index must be an integer in \[0, 2\), got True$"):  # not env 1
        EpisodeRecorder(tmp_path / "x.rrd", pair, env_index=True)
    with EpisodeRecorder(tmp_path / "z.rrd", env) as rec:
        with pytest.raises(ValueError, match="reward"):
            rec.log_step(env, TensorDict({}, batch_size=[1]))
        with pytest.raises(ValueError, match="the env the recorder was built with"):
            rec.log_step(DataCollectionEnv(CFG))


def test_ned_to_view_closed_form_and_blueprint():
    np.testing.assert_array_equal(ned_to_view([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0])
    p = torch.tensor([[[10.0, -4.0, 55.0]]], dtype=torch.float64)
    np.testing.assert_allclose(ned_to_view(p), [[[-4.0, 10.0, -55.0]]])
    np.testing.assert_allclose(NED_TO_VIEW @ np.array([10.0, -4.0, 55.0]), [-4.0, 10.0, -55.0])
    assert np.linalg.det(NED_TO_VIEW) == pytest.approx(1.0)  # a rotation, not a mirror image
    with pytest.raises(ValueError, match="last dimension of 3"):
        ned_to_view(np.zeros((4, 2)))
    assert isinstance(default_blueprint(), rrb.Blueprint)


def test_the_picture_of_a_recording_is_drawn_from_the_file(tmp_path):
    """episode_arrays reads back what the env did (paths, collections, series); the PNG is written."""
    ref = reference_run()
    path = record_episode(DataCollectionEnv(CFG, seed=0), GreedyPolicy(CFG), tmp_path / "ep.rrd")
    ep = episode_arrays(path)
    eta = np.stack(ref["eta"])  # [T + 1, A, 6]
    assert len(ep["paths"]) == 2
    for a, p in enumerate(ep["paths"]):
        np.testing.assert_allclose(p, view(eta[:, a, :3]), atol=1e-4)
    ssn = DataCollectionEnv(CFG, seed=0).rollout(STEPS, GreedyPolicy(CFG))["next", "episode", "ssn"][0, -1]
    assert len(ep["collections"]) == int(ssn) > 0
    steps, reward = ep["reward"]
    assert steps.tolist() == list(range(1, STEPS + 1))
    np.testing.assert_allclose(reward, np.stack(ref["reward"]), atol=1e-5)
    assert ep["names"]["depth"] == ["auv0", "auv0 ref", "auv1", "auv1 ref"]
    np.testing.assert_allclose(ep["depth"][1][:, [0, 2]], eta[:, :, 2], atol=1e-4)
    png = plot_recording(path)
    assert png == tmp_path / "ep.png" and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    start = record_episode(DataCollectionEnv(CFG, seed=0), GreedyPolicy(CFG), tmp_path / "start.rrd", steps=0)
    assert episode_arrays(start)["reward"][1].shape == (0, 0) and plot_recording(start).stat().st_size > 0

    other = rr.RecordingStream("other")
    other.save(str(tmp_path / "other.rrd"))
    other.log("x", rr.Points3D([[0.0, 0.0, 0.0]]), static=True)
    other.flush()
    other.disconnect()
    with pytest.raises(ValueError, match="not an episode recording"):
        episode_arrays(tmp_path / "other.rrd")
    with pytest.raises(FileNotFoundError, match="no recording"):
        episode_arrays(tmp_path / "missing.rrd")


def test_kept_generators_restore_the_cuda_global_rng_too(monkeypatch):
    """On CUDA a policy may draw from the CUDA global RNG during a recording; training's stream must
    not shift. CPU-only here, so the CUDA RNG is a stand-in that records what it is given."""
    from oceandiv.viz.recording import _kept_generators

    state = {"cuda": [torch.tensor([1, 2, 3], dtype=torch.uint8)]}
    monkeypatch.setattr(torch.cuda, "is_initialized", lambda: True)
    monkeypatch.setattr(torch.cuda, "get_rng_state_all", lambda: [s.clone() for s in state["cuda"]])
    monkeypatch.setattr(torch.cuda, "set_rng_state_all", lambda states: state.update(cuda=list(states)))
    gen = torch.Generator().manual_seed(5)
    cpu_before, gen_before = torch.get_rng_state(), gen.get_state()
    with _kept_generators([gen]):
        torch.rand(3), torch.rand(3, generator=gen)
        state["cuda"] = [torch.tensor([9, 9, 9], dtype=torch.uint8)]  # the recording drew on the GPU
    assert torch.equal(state["cuda"][0], torch.tensor([1, 2, 3], dtype=torch.uint8))
    assert torch.equal(torch.get_rng_state(), cpu_before) and torch.equal(gen.get_state(), gen_before)


def _view_origins(node):
    contents = getattr(node, "contents", None)
    if isinstance(contents, (list, tuple)):
        return [o for c in contents for o in _view_origins(c)]
    return [str(node.origin)]


def test_every_view_of_the_default_blueprint_shows_logged_entities(recorded):
    # a renamed entity would leave its panel empty without an error
    origins = _view_origins(default_blueprint().root_container)
    assert len(origins) == 7
    logged = set(recorded["static"]) | set(recorded["rows"])
    for origin in origins:
        assert any(p == "/" + origin or p.startswith("/" + origin + "/") for p in logged), origin


def test_run_recorded_episode_offers_every_state_a_decision_is_taken_in(tmp_path):
    """on_state sees states 0 .. steps; a state that ends the episode (its last step's) gets none,
    and the steps taken are returned."""
    from oceandiv.viz.rerun_log import run_recorded_episode

    cfg = DataCollectionConfig(episode_s=5.0)
    for steps, states, taken in ((None, [0, 1, 2, 3, 4], 5), (3, [0, 1, 2, 3], 3)):
        env = DataCollectionEnv(cfg, seed=0)
        seen = []
        with EpisodeRecorder(tmp_path / f"states_{steps}.rrd", env) as rec:
            n = run_recorded_episode(rec, env, GreedyPolicy(cfg), steps,
                                     on_state=lambda r, i, td: seen.append((i, int(env.steps[0]))))
        assert n == taken and [i for i, _ in seen] == states
        assert all(i == s for i, s in seen)  # state i is the env after i steps
        assert rec.frames == taken + 1
