"""agents/: action scaling, SB3 adapter, numpy export parity, loader errors, the pretrained file."""
from __future__ import annotations

import numpy as np
import pytest

from agents.exported import PRETRAINED, ExportedPolicy, from_sb3, load_policy
from agents.sb3_policy import SB3Policy
from agents.scaling import ActionScaling, NormalizedActionVecEnv
from mrb_gym.envs import observation as ob
from mrb_gym.policy import Policy


def test_scaling_maps_ends_and_clips():
    s = ActionScaling(0.0, 8.0)
    np.testing.assert_allclose(s.to_amps(np.array([-1.0, 0.0, 1.0, 3.0, -7.0])), [0, 4, 8, 8, 0])
    np.testing.assert_allclose(s.to_amps(s.from_amps(np.array([0.5, 7.25]))), [0.5, 7.25], atol=1e-6)
    with pytest.raises(ValueError, match="low < high"):
        ActionScaling(8.0, 8.0)


@pytest.fixture(scope="module")
def trained():
    """A briefly trained PPO with VecNormalize statistics that are far from identity."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    from agents.vec_env import make_sb3_vec_env

    torch.set_num_threads(1)
    env = VecNormalize(NormalizedActionVecEnv(make_sb3_vec_env(4, seed=1, preset="rig", scenario="random",
                                                               randomize=True)), clip_obs=5.0)
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=128, n_epochs=2, seed=1, device="cpu")
    model.learn(512)
    env.training = False
    return model, env


def _random_obs(n, seed=0):
    rng = np.random.default_rng(seed)
    # wider than the Box: also exercises the normalization clip
    return rng.uniform(ob.LOW - 1.0, ob.HIGH + 1.0, (n, ob.OBS_DIM)).astype(np.float32)


def test_export_parity_with_sb3(trained, tmp_path):
    model, env = trained
    sb3 = SB3Policy(model, env)
    exp = load_policy(from_sb3(model, env, sb3.scaling, {"name": "t"}).save(tmp_path / "p.npz"))
    obs = _random_obs(10_000)
    a_sb3, _ = sb3.predict(obs)
    a_np, _ = exp.predict(obs)
    assert a_np.shape == (10_000, 1) and a_np.dtype == np.float32
    assert np.max(np.abs(a_np - a_sb3)) < 1e-5
    # not a degenerate comparison: actions vary, and both clip ends are exercised or near
    assert np.ptp(a_sb3) > 0.1
    y = exp.net_action(obs)
    assert np.all((a_np >= 0) & (a_np <= 8))
    np.testing.assert_allclose(exp.scaling.to_amps(y), a_np)


def test_parity_single_observation_shapes(trained):
    model, env = trained
    sb3, exp = SB3Policy(model, env), from_sb3(model, env)
    o = _random_obs(1, seed=3)[0]
    a1, _ = exp.predict(o)
    a2, _ = sb3.predict(o)
    assert a1.shape == (1,) and a2.shape == (1,)
    assert abs(float(a1[0]) - float(a2[0])) < 1e-5
    with pytest.raises(ValueError, match="shape"):
        exp.predict(np.zeros(6))


def test_policies_satisfy_protocol(trained):
    model, env = trained
    assert isinstance(SB3Policy(model, env), Policy)
    assert isinstance(from_sb3(model, env), Policy)


def test_sb3_adapter_takes_an_ampere_action_model_as_is():
    """A model trained on the env's Box(0, 8 A) (rl-baselines3-zoo) acts in A: no [-1, 1] scaling."""
    from stable_baselines3 import PPO

    from agents.vec_env import make_sb3_vec_env

    model = PPO("MlpPolicy", make_sb3_vec_env(2, seed=0), n_steps=8, batch_size=8, device="cpu")
    with pytest.raises(ValueError, match="acts in amperes"):
        SB3Policy(model, scaling=ActionScaling())
    pol = SB3Policy(model)
    obs = _random_obs(200)
    a, _ = pol.predict(obs)
    y, _ = model.predict(obs, deterministic=True)
    assert pol.scaling is None and np.array_equal(a, y.astype(np.float32))  # SB3's clip to the box, unscaled


def test_metadata_and_scaling_travel_with_file(trained, tmp_path):
    model, env = trained
    p = from_sb3(model, env, ActionScaling(0.0, 6.0), {"name": "ppo-x", "config": {"a": 1}}).save(tmp_path / "q.npz")
    q = load_policy(p)
    assert q.scaling == ActionScaling(0.0, 6.0) and q.name == "ppo-x" and q.metadata["config"] == {"a": 1}
    np.testing.assert_allclose(q.obs_mean, env.obs_rms.mean)
    assert q.obs_clip == 5.0


def test_bad_files_raise_clear_errors(trained, tmp_path):
    model, env = trained
    good = from_sb3(model, env).save(tmp_path / "good.npz")
    data = good.read_bytes()
    trunc = tmp_path / "truncated.npz"
    trunc.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="truncated.npz"):
        load_policy(trunc)
    junk = tmp_path / "junk.npz"
    junk.write_text("not a policy")
    with pytest.raises(ValueError, match="junk.npz"):
        load_policy(junk)
    with pytest.raises(ValueError, match="not found"):
        load_policy(tmp_path / "missing.npz")
    other = tmp_path / "other.npz"
    np.savez(other, x=np.zeros(3))
    with pytest.raises(ValueError, match="missing"):
        load_policy(other)
    with pytest.raises(ValueError, match="not a readable stable-baselines3"):
        SB3Policy.load(junk)


def test_wrong_layer_shapes_rejected(tmp_path):
    d = ob.OBS_DIM
    pol = ExportedPolicy([(np.zeros((4, d)), np.zeros(4)), (np.zeros((1, 5)), np.zeros(1))], "tanh",
                         np.zeros(d), np.ones(d), 10.0, 1e-8, ActionScaling())
    p = pol.save(tmp_path / "bad.npz")
    with pytest.raises(ValueError, match="layer 1"):
        load_policy(p)


@pytest.mark.parametrize("preset", ["paper", "rig"])
def test_pretrained_loads_and_acts(preset):
    from agents.exported import load_pretrained
    from baselines.pid import PaperPID
    from mrb_gym.rollout import run
    from mrb_gym.scenarios import PAPER_TESTS

    pol = load_pretrained(preset)
    assert isinstance(pol, Policy)
    assert pol.metadata["config"]["env"]["preset"] == preset  # trained for the actuator it is given
    assert PRETRAINED[preset].stat().st_size < 100_000  # small enough to live in git
    sc = PAPER_TESTS["paper-10kg-500rpm"]
    tr = run(pol, sc, preset=preset, seed=0)
    assert not tr.terminated
    # it brakes the wheel from 127.5 rad/s down to the target and stays near it (the tighter
    # issue-4 targets are measured, not asserted, by benchmarks/learned_targets.py)
    assert abs(tr.speed[-200:].mean() - sc.targets[0]) < 0.05 * sc.targets[0]
    pid = run(PaperPID(), sc, preset=preset, seed=0)
    # and is in the same league as the paper's PID (targets are checked by benchmarks/learned_targets.py)
    assert np.abs(tr.speed - tr.target).sum() < 1.5 * np.abs(pid.speed - pid.target).sum()


def test_the_rig_policy_keeps_its_promise():
    """agents/pretrained/ppo_mrbrake_rig.npz (``pretrained`` on the rig: configs/ppo_lowdip.toml, then
    configs/ppo_lowdip_ft.toml, seed 0): it filters the deceleration itself, and on a random suite of
    the rig preset (suite 0, loads 5-20 kg, not the validation suite it was picked on) it takes at
    least 80 % of the achievable gain over the PID with no test dipping more than 1 % below the target
    after first reaching it (issue 10's targets)."""
    import train
    from mrb_gym.metrics import DIP_LIMIT, dip, trace_metrics
    from mrb_gym.rollout import run_suite
    from mrb_gym.scenarios import resolve_suite
    from mrb_gym.targets import suite_bounds, suite_gain_shares

    pol = load_policy(PRETRAINED["rig"])
    assert pol.accel_filter == 0.25
    cfg_file = train.DEFAULT_CONFIG.with_name("ppo_lowdip_ft.toml")
    train.check_config(train.resolve_config(train.parse_args(["--config", str(cfg_file)])), str(cfg_file))
    cfg = train.load_config(cfg_file)
    for sec in ("env", "reward", "ppo", "policy"):  # trained by the shipped config
        assert {k: v for k, v in pol.metadata["config"][sec].items() if k != "n_envs"} == \
               {k: v for k, v in cfg[sec].items() if k != "n_envs"}, sec
    assert pol.metadata["config"]["train"]["init_from"] == cfg["train"]["init_from"]
    scs = resolve_suite("random", seed=0, episodes=30)
    trs = run_suite(pol, scs, preset="rig", seed=0)
    assert max(dip(trace_metrics(t), sc.final_target) for sc, t in zip(scs, trs)) <= DIP_LIMIT
    share = suite_gain_shares({"p": {sc.name: t.charged_iae for sc, t in zip(scs, trs)}}, scs, "rig",
                              suite_bounds(scs, "rig"), seed=0)["p"]
    assert share >= 0.8


def test_pretrained_is_chosen_by_actuator(tmp_path):
    from agents.exported import load_pretrained
    from mrb_gym import presets

    # an identified rig (a parameter file) with the rig's lags gets the rig policy
    f = tmp_path / "my_rig.json"
    presets.get_params("rig").replace(inertia=0.9).save(f)
    assert load_pretrained(f).metadata["config"]["env"]["preset"] == "rig"
    assert load_pretrained(presets.get_params("paper")).metadata["config"]["env"]["preset"] == "paper"
    # an actuator far from both (0.1 s) still gets the nearest, with a warning to train its own
    slow = presets.get_params("rig").replace(dead_time=0.02, tau_coil=0.06, tau_mag=0.02)
    with pytest.warns(UserWarning, match="Train one on its twin"):
        assert load_pretrained(slow).metadata["config"]["env"]["preset"] == "paper"


def _default_teacher(preset="rig"):
    from agents.teacher import LeadPI

    return LeadPI.for_preset(preset)


def test_teacher_is_a_function_of_the_observation():
    # what makes it cloneable by an MLP: batch rows are independent and reset() changes nothing
    t = _default_teacher()
    obs = np.random.default_rng(1).uniform(ob.LOW, ob.HIGH, (64, ob.OBS_DIM)).astype(np.float32)
    u = t.predict(obs)[0]
    assert u.shape == (64, 1) and np.all((u >= 0) & (u <= 8.0))
    t.reset()
    rows = np.array([t.predict(o)[0] for o in obs])
    np.testing.assert_array_equal(rows.reshape(-1), u.reshape(-1))


@pytest.mark.parametrize("preset", ["paper", "rig"])
def test_teacher_beats_paper_pid_on_every_paper_test(preset):
    # what the clone is taught must itself meet the issue-4 per-test targets on its preset
    from baselines.pid import PaperPID
    from mrb_gym.bounds import time_optimal
    from mrb_gym.metrics import charged_iae, trace_metrics
    from mrb_gym.rollout import run
    from mrb_gym.scenarios import PAPER_TESTS

    for k, sc in enumerate(PAPER_TESTS.values()):
        tr = run(_default_teacher(preset), sc, preset=preset, seed=k)
        m = trace_metrics(tr)
        assert charged_iae(tr, sc.duration) < charged_iae(run(PaperPID(), sc, preset=preset, seed=k), sc.duration), sc.name
        assert m["excursion_below"] <= 0.01 * sc.final_target, sc.name
        assert m["t_settle"] is not None and m["t_settle"] <= 1.15 * time_optimal(sc, preset).t_settle, sc.name


def test_teacher_search_ranks_the_shipped_gains_above_a_lead_free_teacher():
    # scripts/tune_teacher.py is how GAINS were found: its objective must prefer them to a teacher
    # without the switch-off lead (which undershoots on the rig's 0.24 s actuator), and a short
    # search never returns something worse than its start
    from _scripts import load_script

    from agents.teacher import GAINS, LeadPI
    from mrb_gym.targets import paper_test_rows

    tt = load_script("scripts/tune_teacher.py")
    shipped = tt.cost(paper_test_rows(LeadPI.for_preset("rig"), "rig"))
    no_lead = paper_test_rows(LeadPI(**{**GAINS["rig"], "tau_lead": 0.0}), "rig")
    assert any(r.undershoot > 0.01 for r in no_lead)
    assert tt.cost(no_lead) > shipped + 100
    best, c = tt.tune("rig", 2, seed=0, log=lambda s: None)
    assert c <= shipped and set(best) == set(tt.RANGES)


def _linear_policy(gain: float, output_map: str) -> ExportedPolicy:
    """One linear layer: the network output is gain × (normalized error entry)."""
    W = np.zeros((1, ob.OBS_DIM), np.float32)
    W[0, ob.ERROR] = gain
    return ExportedPolicy([(W, np.zeros(1, np.float32))], "tanh", np.zeros(ob.OBS_DIM), np.ones(ob.OBS_DIM),
                          10.0, 1e-8, ActionScaling(0.0, 8.0), {"name": "lin"}, name="lin", output_map=output_map)


@pytest.mark.parametrize("output_map", ["clip", "tanh", "amps"])
def test_exported_output_stays_in_0_to_i_max_and_round_trips(output_map, tmp_path):
    # whatever the network computes, the command is within [0, 8] A; the file keeps its output map
    pol = _linear_policy(1e3, output_map)
    obs = np.zeros((3, ob.OBS_DIM), np.float32)
    obs[:, ob.ERROR] = [-5.0, 0.0, 5.0]
    a = pol.predict(obs)[0][:, 0]
    assert a.min() >= 0.0 and a.max() <= 8.0 and a[0] == 0.0 and a[2] == 8.0
    back = load_policy(pol.save(tmp_path / f"{output_map}.npz"))
    assert back.output_map == output_map
    np.testing.assert_array_equal(back.predict(obs)[0], pol.predict(obs)[0])


def test_a_malformed_policy_file_is_refused_naming_the_problem(tmp_path):
    good = tmp_path / "good.npz"
    _linear_policy(1.0, "clip").save(good)
    base = dict(np.load(good, allow_pickle=False))

    def write(**change):
        p = tmp_path / "bad.npz"
        with open(p, "wb") as f:
            np.savez(f, **{**base, **change})
        return p

    for change, msg in ((dict(b0=np.array([np.nan], np.float32)), "NaN or inf weights"),
                        (dict(obs_mean=np.full(ob.OBS_DIM, np.nan)), "obs_mean must be 8 finite numbers"),
                        (dict(obs_var=np.ones(7)), "obs_var must be 8 finite numbers"),
                        (dict(obs_mean=np.zeros(7)), r"layer 0 has shapes W\(1, 8\)"),
                        (dict(obs_var=-np.ones(ob.OBS_DIM)), "negative"),
                        (dict(output_map=np.str_("softplus")), "unknown output_map")):
        with pytest.raises(ValueError, match=msg):
            load_policy(write(**change))
    no_map = {k: v for k, v in base.items() if k != "output_map"}
    p = tmp_path / "nomap.npz"
    with open(p, "wb") as f:
        np.savez(f, **no_map)
    with pytest.raises(ValueError, match="needs output_map"):
        load_policy(p)
    for change, msg in ((dict(obs_mean=np.zeros(5), obs_var=np.ones(5)), "obs_mean has 5 entries"),
                        (dict(n_layers=np.int64(2)), "missing layer array 'W1'"),
                        (dict(frame_stack=np.int64(0)), "frame_stack must be >= 1, got 0")):
        with pytest.raises(ValueError, match=msg):
            load_policy(write(**change))
    # older versions: 2 keeps its output map, and refuses a file without one; 1 is always "clip"
    amps = dict(np.load(_linear_policy(1.0, "amps").save(tmp_path / "amps.npz"), allow_pickle=False))
    v2 = {k: v for k, v in amps.items() if k != "frame_stack"} | {"format_version": np.int64(2)}
    assert load_policy(write(**v2)).output_map == "amps"

    def exact(name, arrays):  # exactly these arrays (write() keeps every key of the good file)
        with open(tmp_path / name, "wb") as f:
            np.savez(f, **arrays)
        return tmp_path / name

    with pytest.raises(ValueError, match="needs output_map"):
        load_policy(exact("v2nomap.npz", {k: v for k, v in v2.items() if k != "output_map"}))
    v1 = {k: v for k, v in v2.items() if k != "output_map"} | {"format_version": np.int64(1)}
    assert load_policy(exact("v1.npz", v1)).output_map == "clip"
    # a zero variance is a constant input (epsilon keeps it finite); a file without metadata loads
    q = load_policy(exact("lean.npz", {k: v for k, v in base.items() if k != "metadata"}
                          | {"obs_var": np.zeros(ob.OBS_DIM)}))
    assert q.metadata == {} and np.all(np.isfinite(q.predict(np.ones(ob.OBS_DIM))[0]))



def test_exported_policy_checks_its_arguments_and_its_file_fields(tmp_path):
    """A policy built in code or read from a file refuses an unknown output map and a mean clip that
    is not a number > 0 (NaN included), naming both; a finite clip > 0, below 1 too, is kept and binds."""
    W, b = np.zeros((1, ob.OBS_DIM), np.float32), np.zeros(1, np.float32)
    args = ([(W, b)], "tanh", np.zeros(ob.OBS_DIM), np.ones(ob.OBS_DIM), 10.0, 1e-8, ActionScaling(0.0, 8.0))
    with pytest.raises(ValueError, match="unknown output_map 'softplus'; expected one of clip, tanh, amps"):
        ExportedPolicy(*args, output_map="softplus")
    for bad in (-1.0, 0.0, float("nan"), "1"):
        with pytest.raises(ValueError, match="mean_clip must be a number > 0"):
            ExportedPolicy(*args, output_map="tanh", mean_clip=bad)
    with pytest.raises(ValueError, match="mean_clip applies to the tanh output map only, not 'clip'"):
        ExportedPolicy(*args, output_map="clip", mean_clip=2.0)
    with pytest.raises(ValueError, match="frame_stack must be an integer >= 1, got 0"):
        ExportedPolicy(*args, frame_stack=0)
    with pytest.raises(ValueError, match=r"unknown activation 'sigmoid'; expected one of \['relu', 'tanh'\]"):
        ExportedPolicy(*args[:1], "sigmoid", *args[2:])
    # the actor computes in float32, as torch does (parity with SB3 ~1e-7), whatever dtype it is given
    wide = ExportedPolicy([(W.astype(np.float64), b.astype(np.float64))], *args[1:])
    assert all(w.dtype == np.float32 and c.dtype == np.float32 for w, c in wide.weights)
    pol = _linear_policy(1e3, "tanh")
    clipped = ExportedPolicy(pol.weights, "tanh", pol.obs_mean, pol.obs_var, 10.0, 1e-8, pol.scaling,
                             output_map="tanh", mean_clip=0.5)
    obs = np.zeros((2, ob.OBS_DIM), np.float32)
    obs[:, ob.ERROR] = [-5.0, 5.0]
    expect = pol.scaling.to_amps(np.tanh(np.float32([[-0.5], [0.5]])))
    np.testing.assert_allclose(load_policy(clipped.save(tmp_path / "c.npz")).predict(obs)[0], expect, rtol=1e-6)
    base = dict(np.load(tmp_path / "c.npz", allow_pickle=False))
    for change, msg in ((dict(mean_clip=np.float64(0.0)), "mean_clip must be > 0, got 0.0"),
                        (dict(mean_clip=np.float64(np.nan)), "mean_clip must be > 0, got nan"),
                        (dict(format_version=np.int64(99)), r"format_version 99, this loader reads \(1, 2, 3, 4, 5\)")):
        with open(tmp_path / "bad.npz", "wb") as f:
            np.savez(f, **{**base, **change})
        with pytest.raises(ValueError, match=msg):
            load_policy(tmp_path / "bad.npz")


@pytest.mark.parametrize("output_map", ["clip", "tanh", "amps"])
def test_exported_actions_are_float32_for_any_input_dtype(output_map):
    # SB3's predict returns float32; so must the export, whatever dtype the observation has
    pol = _linear_policy(1.0, output_map)
    for dtype in (np.float32, np.float64):
        a, _ = pol.predict(np.ones((3, ob.OBS_DIM), dtype))
        assert a.dtype == np.float32 and a.shape == (3, 1)
        assert pol.predict(np.ones(ob.OBS_DIM, dtype))[0].dtype == np.float32

@pytest.fixture(scope="module")
def stacked():
    """A briefly trained PPO on VecFrameStack(VecNormalize(road sims), 3) with 40-step episodes,
    so a run of a few hundred steps crosses several autoresets."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecFrameStack, VecNormalize

    from agents.vec_env import make_road_sb3_vec_env

    torch.set_num_threads(1)
    norm = VecNormalize(NormalizedActionVecEnv(make_road_sb3_vec_env(3, seed=2, max_episode_steps=40)), clip_obs=5.0)
    env = VecFrameStack(norm, 3)
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=96, n_epochs=2, seed=2, device="cpu")
    model.learn(384)
    norm.training = False
    return model, norm, env


def test_frame_stacked_export_follows_sb3_across_autoresets(stacked, tmp_path):
    """The exported policy keeps each row's last k observations itself and clears a row on its
    episode start: step for step the actions of SB3 on its VecFrameStack, through autoresets."""
    model, norm, env = stacked
    exp = load_policy(from_sb3(model, norm, norm.venv.scaling, frame_stack=3).save(tmp_path / "fs.npz"))
    assert exp.frame_stack == 3 and exp.weights[0][0].shape[1] == 3 * norm.observation_space.shape[0]
    env.seed(5)
    obs = env.reset()
    start, worst, ends, spread = np.ones(3, dtype=bool), 0.0, 0, []
    for _ in range(150):
        a, _ = model.predict(obs, deterministic=True)
        b, _ = exp.predict(norm.get_original_obs(), episode_start=start)
        worst = max(worst, float(np.max(np.abs(norm.venv.scaling.to_amps(np.clip(a, -1, 1)) - b))))
        spread.append(b[:, 0])
        obs, _, done, _ = env.step(a)
        start = done.copy()
        ends += int(done.sum())
    assert ends >= 6  # every row restarted at least twice
    assert worst < 1e-5
    assert np.ptp(spread) > 0.01  # the actions vary: not a constant-output comparison
    # without the row clear the stacks would carry the last stop's observations into the next
    exp.reset()
    env.seed(5)
    obs = env.reset()
    first, _ = exp.predict(norm.get_original_obs(), episode_start=np.ones(3, dtype=bool))
    assert np.allclose(first, norm.venv.scaling.to_amps(np.clip(model.predict(obs, deterministic=True)[0], -1, 1)),
                       atol=1e-5)


def test_frame_stack_is_checked_and_old_files_load_as_one_frame(stacked, trained, tmp_path):
    model, norm, _ = stacked
    with pytest.raises(ValueError, match="not 2 stacked observations"):
        from_sb3(model, norm, norm.venv.scaling, frame_stack=2)
    for bad in (0, True, 2.0):  # not a count: refused, not silently read as 1 or 2
        with pytest.raises(ValueError, match="frame_stack must be an integer >= 1"):
            ExportedPolicy([(np.zeros((1, 7)), np.zeros(1))], "tanh", np.zeros(7), np.ones(7), 5.0, 1e-8,
                           ActionScaling(), frame_stack=bad)
    exp = from_sb3(model, norm, norm.venv.scaling, frame_stack=3)
    with pytest.raises(ValueError, match=r"episode_start must have shape \(2,\), got \(3,\)"):
        exp.predict(np.zeros((2, 7)))
        exp.predict(np.zeros((2, 7)), episode_start=np.ones(3, dtype=bool))
    # a format-3 file that lost its frame_stack, and a version-2 file (one frame, as shipped before)
    p = exp.save(tmp_path / "fs.npz")
    with pytest.raises(ValueError, match="needs frame_stack"):
        load_policy(_edited(p, tmp_path / "nofs.npz", drop="frame_stack"))
    with pytest.raises(ValueError, match="layer 0 has shapes"):
        load_policy(_edited(p, tmp_path / "wrongk.npz", frame_stack=np.int64(2)))
    m1, env1 = trained
    with np.load(from_sb3(m1, env1).save(tmp_path / "one.npz")) as z:
        d1 = {k: z[k] for k in z.files if k != "frame_stack"}
    np.savez(tmp_path / "v2.npz", **{**d1, "format_version": np.int64(2)})
    assert load_policy(tmp_path / "v2.npz").frame_stack == 1


def _edited(src, dst, drop: str | None = None, **fields):
    """A copy of policy file ``src`` at ``dst`` without field ``drop`` and with ``fields`` set."""
    with np.load(src) as z:
        d = {k: z[k] for k in z.files if k != drop}
    np.savez(dst, **{**d, **fields})
    return dst


def test_frame_stack_semantics_without_sb3():
    """k = 2 on a random network: each row sees [previous, current] observation, [mean, first] at
    an episode start, independently of the other rows; reset() forgets every row."""
    rng = np.random.default_rng(0)
    d, k = 7, 2
    mean, var = rng.normal(size=d), rng.uniform(0.5, 2.0, d)
    W0, W1 = rng.normal(size=(16, k * d)), rng.normal(size=(1, 16))
    pol = ExportedPolicy([(W0, np.zeros(16)), (W1, np.zeros(1))], "tanh", mean, var, 5.0, 1e-8, ActionScaling())
    pol = ExportedPolicy(pol.weights, "tanh", mean, var, 5.0, 1e-8, ActionScaling(), frame_stack=k)
    o = rng.normal(size=(4, 2, d))  # 4 periods, 2 rows

    def expect(prev, cur):
        return pol.to_amps(pol.net_action(np.concatenate([prev, cur], axis=1)))

    a0, _ = pol.predict(o[0], episode_start=np.ones(2, dtype=bool))
    np.testing.assert_allclose(a0, expect(np.tile(mean, (2, 1)), o[0]), atol=1e-6)
    a1, _ = pol.predict(o[1], episode_start=np.zeros(2, dtype=bool))
    np.testing.assert_allclose(a1, expect(o[0], o[1]), atol=1e-6)
    a2, _ = pol.predict(o[2], episode_start=np.array([True, False]))  # row 0 restarts, row 1 goes on
    np.testing.assert_allclose(a2, expect(np.stack([mean, o[1][1]]), o[2]), atol=1e-6)
    # episode_start as 0/1 numbers (a list, floats) is a mask as bools are, not row indices
    for flags in ([0, 1], np.array([0.0, 1.0])):
        twin = ExportedPolicy(pol.weights, "tanh", mean, var, 5.0, 1e-8, ActionScaling(), frame_stack=k)
        twin.predict(o[1])
        b2, _ = twin.predict(o[2], episode_start=flags)  # row 1 restarts, row 0 goes on
        np.testing.assert_allclose(b2, expect(np.stack([o[1][0], mean]), o[2]), atol=1e-6)
    # one observation of shape (d,) takes a scalar episode_start
    one = ExportedPolicy(pol.weights, "tanh", mean, var, 5.0, 1e-8, ActionScaling(), frame_stack=k)
    one.predict(o[0][0])
    c1, _ = one.predict(o[1][0], episode_start=np.bool_(True))
    np.testing.assert_allclose(c1, expect(mean[None], o[1][:1])[0], atol=1e-6)
    assert not np.allclose(a1, expect(np.tile(mean, (2, 1)), o[1]), atol=1e-3)  # the history matters
    pol.reset()
    a3, _ = pol.predict(o[3])
    np.testing.assert_allclose(a3, expect(np.tile(mean, (2, 1)), o[3]), atol=1e-6)



def _untrained(algo: str, box: str, net_arch=(16, 16), norm_obs: bool = True, scale: bool = True,
               policy_extra: dict | None = None, **kw):
    """An untrained PPO/SAC/TD3/TQC on the rig env's observation, its last layer scaled up so the
    actions span the box (both ends of the clip or the tanh are exercised).  ``box``: "amps" (the
    env's Box(0, 8) A), "amps6" (Box(0, 6) A through gymnasium's RescaleAction: a driver with
    another limit) or "normalized" (train.py's Box(-1, 1))."""
    import gymnasium as gym
    import torch
    from gymnasium.wrappers import RescaleAction
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from agents.sb3_policy import algo_class

    try:
        cls = algo_class(algo)
    except ValueError:
        pytest.skip("sb3-contrib not installed")
    torch.set_num_threads(1)
    make = ((lambda: RescaleAction(gym.make("MRBrakeRig-v0"), np.float32(0.0), np.float32(6.0))) if box == "amps6"
            else (lambda: gym.make("MRBrakeRig-v0")))
    env = DummyVecEnv([make])
    env = NormalizedActionVecEnv(env) if box == "normalized" else env
    norm = VecNormalize(env, norm_obs=norm_obs, clip_obs=4.0)
    if norm_obs:
        rng = np.random.default_rng(7)
        norm.obs_rms.mean, norm.obs_rms.var = rng.uniform(-0.5, 0.5, ob.OBS_DIM), rng.uniform(0.01, 2.0, ob.OBS_DIM)
    norm.training = False
    model = cls("MlpPolicy", norm, policy_kwargs={"net_arch": list(net_arch), **(policy_extra or {})}, device="cpu",
                seed=7, **kw)
    if scale:
        mu = getattr(getattr(model, "actor", None), "mu", None)
        last = {"PPO": lambda: model.policy.action_net, "TD3": lambda: mu[-2]}.get(
            algo, lambda: mu[0] if isinstance(mu, torch.nn.Sequential) else mu)()  # gSDE: Linear + Hardtanh
        with torch.no_grad():
            last.weight.mul_(3000.0 if algo == "PPO" else 30.0)  # PPO's action_net starts at gain 0.01
    return model, norm


def _parity(model, norm, scaling, tmp_path, lo: float, hi: float, **from_kw):
    """The saved export against SB3Policy over random observations; returns the export."""
    sb3 = SB3Policy(model, norm, scaling)
    exp = load_policy(from_sb3(model, norm, scaling, **from_kw).save(tmp_path / "x.npz"))
    obs = _random_obs(4000, seed=8)
    a_sb3, _ = sb3.predict(obs)
    a, _ = exp.predict(obs)
    # 1e-4 A, not the shipped files' 1e-5: the scaled-up last layer puts outputs near 10³ before
    # the clip or tanh, where float32 rounding alone is ~1e-5
    assert np.max(np.abs(a - a_sb3)) < 1e-4
    assert exp.scaling == ActionScaling(lo, hi) and a.min() < lo + 0.5 and a.max() > hi - 0.5
    return exp


@pytest.mark.parametrize("box", ["amps", "amps6", "normalized"])
@pytest.mark.parametrize("algo", ["PPO", "SAC", "TD3", "TQC"])
def test_every_actor_exports_as_sb3_acts(algo, box, tmp_path):
    """PPO (the Gaussian mean, clipped), SAC and TQC (tanh of mu(latent_pi)) and TD3 (mu ending in
    Tanh), each with SB3's default activation, on the env's ampere box, on another driver's box
    (SB3 clips or rescales onto it) and on Box(-1, 1) through a scaling: the saved export acts as
    SB3Policy does over the whole range, and says which output map it applies."""
    model, norm = _untrained(algo, box)
    scaling = ActionScaling(-0.5, 8.5) if box == "normalized" else None
    lo, hi = {"amps": (0.0, 8.0), "amps6": (0.0, 6.0), "normalized": (-0.5, 8.5)}[box]
    exp = _parity(model, norm, scaling, tmp_path, lo, hi, metadata={"name": "x"})
    squashed = algo != "PPO"
    assert exp.output_map == ("tanh" if squashed else "clip" if box == "normalized" else "amps")
    assert exp.metadata["algo"] == algo and exp.activation == ("relu" if squashed else "tanh") and exp.name == "x"


@pytest.mark.parametrize("clip_mean", [2.0, 0.0])
@pytest.mark.parametrize("box", ["amps", "normalized"])
@pytest.mark.parametrize("algo", ["SAC", "TQC"])
def test_gsde_actors_export_with_their_clipped_mean(algo, box, clip_mean, tmp_path):
    """gSDE SAC and TQC: SB3 clips the Gaussian's mean with a Hardtanh(±clip_mean) before the tanh.
    The export keeps the clip (a version-4 file with ``mean_clip``; clip_mean 0 means none, and a
    version-3 file), and acts as SB3Policy does where the clip binds."""
    model, norm = _untrained(algo, box, use_sde=True, policy_extra={"clip_mean": clip_mean})
    scaling = ActionScaling(-0.5, 8.5) if box == "normalized" else None
    lo, hi = (-0.5, 8.5) if box == "normalized" else (0.0, 8.0)
    exp = _parity(model, norm, scaling, tmp_path, lo, hi)
    with np.load(tmp_path / "x.npz") as z:
        assert int(z["format_version"]) == (4 if clip_mean else 3) and ("mean_clip" in z.files) == bool(clip_mean)
    assert exp.mean_clip == (clip_mean if clip_mean else np.inf)
    if clip_mean:  # the clip binds on some observations: without it the export would differ there
        y = exp.net_action(_random_obs(4000, seed=8))
        assert (np.abs(y) > clip_mean).mean() > 0.1
        # a version-4 file without its mean_clip is refused, not run unclipped
        with np.load(tmp_path / "x.npz") as z:
            d = {k: z[k] for k in z.files if k != "mean_clip"}
        np.savez(tmp_path / "bad.npz", **d)
        with pytest.raises(ValueError, match="needs mean_clip"):
            load_policy(tmp_path / "bad.npz")


def test_export_of_a_linear_policy_and_of_raw_observations(tmp_path):
    """No hidden layer (net_arch []), and a VecNormalize of rewards only (``norm_obs=False``: the
    identity normalization); the name defaults to "ppo" without metadata."""
    model, norm = _untrained("SAC", "amps", net_arch=())
    exp = _parity(model, norm, None, tmp_path, 0.0, 8.0)
    assert len(exp.weights) == 1 and exp.name == "ppo"
    assert from_sb3(model, norm).name == "ppo" and from_sb3(model, norm, metadata={"name": "q"}).name == "q"
    model, norm = _untrained("PPO", "amps", norm_obs=False)
    exp = _parity(model, norm, None, tmp_path, 0.0, 8.0)
    assert np.array_equal(exp.obs_mean, np.zeros(ob.OBS_DIM)) and np.array_equal(exp.obs_var, np.ones(ob.OBS_DIM))


def test_export_refuses_what_the_format_cannot_hold():
    """Refused by name, not exported wrong: a gSDE mean clip that is not symmetric, a TD3 actor that does not
    end in Tanh, mixed or unsupported activations, a squashed PPO, a foreign features extractor, a
    scaling for an ampere model, a 2-D action, statistics that do not fill the stacked input."""
    import gymnasium as gym
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecFrameStack, VecNormalize

    model, norm = _untrained("SAC", "amps", use_sde=True)
    model.actor.mu = torch.nn.Sequential(model.actor.mu[0], torch.nn.Hardtanh(-1.0, 2.0))
    with pytest.raises(ValueError, match="symmetric Hardtanh"):
        from_sb3(model, norm)
    for mu, what in (([0, 1, 2, 3, 4], "must end in Tanh"),  # mu without its Tanh
                     ([0, 1, 2, 3, 4, 3], "must end in Tanh"),  # ending in ReLU, as many activations as layers
                     ([0, 5, 2, 3, 4, 5], "mixed activations"),  # Tanh, ReLU hidden, Tanh out
                     ([0, 1, 6, 2, 3, 4, 5], "unsupported layer Dropout in the actor")):
        model, norm = _untrained("TD3", "amps")
        parts = list(model.actor.mu) + [torch.nn.Dropout(0.0)]  # 0-4: L R L R L, 5: Tanh, 6: Dropout
        model.actor.mu = torch.nn.Sequential(*(parts[k] for k in mu))
        with pytest.raises(ValueError, match=what):
            from_sb3(model, norm)
    model, norm = _untrained("SAC", "amps")
    model.actor.latent_pi.append(torch.nn.Dropout(0.0))
    with pytest.raises(ValueError, match="unsupported layer Dropout in the actor"):
        from_sb3(model, norm)
    model, norm = _untrained("PPO", "amps")
    model.policy.mlp_extractor.policy_net.append(torch.nn.Dropout(0.0))
    with pytest.raises(ValueError, match="unsupported layer Dropout in the policy network"):
        from_sb3(model, norm)
    ppo = PPO("MlpPolicy", norm, use_sde=True, policy_kwargs={"squash_output": True, "net_arch": [8]}, device="cpu")
    with pytest.raises(ValueError, match="squashed"):
        from_sb3(ppo, norm)
    ppo = PPO("MlpPolicy", norm, policy_kwargs={"net_arch": [8], "share_features_extractor": False}, device="cpu")
    ppo.policy.pi_features_extractor = torch.nn.Identity()
    with pytest.raises(ValueError, match="flatten features extractor"):
        from_sb3(ppo, norm)
    model, norm = _untrained("SAC", "amps")
    model.actor.features_extractor = torch.nn.Identity()
    with pytest.raises(ValueError, match="flatten features extractor"):
        from_sb3(model, norm)
    with pytest.raises(ValueError, match="a \\[-1, 1\\] scaling does not apply"):
        from_sb3(model, norm, ActionScaling(0.0, 8.0))
    two = PPO("MlpPolicy", "Pendulum-v1", device="cpu")
    two.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    with pytest.raises(ValueError, match="expected a \\(1,\\) Box"):
        from_sb3(two)
    stacked = VecFrameStack(VecNormalize(DummyVecEnv([lambda: gym.make("MRBrakeRig-v0")])), 2)
    ppo = PPO("MlpPolicy", stacked, policy_kwargs={"net_arch": [8]}, device="cpu")
    with pytest.raises(ValueError, match="1 × 8 normalized entries do not fill the model's 16 inputs"):
        from_sb3(ppo, stacked.venv)  # two stacked observations exported as one


def test_decel_filter_semantics():
    """β = 1 is the raw entry; β < 1 is a first-order filter of the deceleration entry only, each
    row starting at its own entry on an episode's first observation; bad β refused."""
    rng = np.random.default_rng(3)
    o = rng.normal(size=(5, 2, ob.OBS_DIM)).astype(np.float32)  # 5 periods, 2 rows
    raw = ob.DecelFilter(1.0)
    for t in range(5):
        np.testing.assert_array_equal(raw(o[t]), o[t])
    f = ob.DecelFilter(0.25)
    out = [f(o[0])] + [f(o[t], episode_start=np.array([t == 3, False])) for t in range(1, 5)]
    ref = [o[0][:, ob.ACCEL].astype(np.float64)]
    for t in range(1, 5):
        nxt = ref[-1] + 0.25 * (o[t][:, ob.ACCEL] - ref[-1])
        if t == 3:
            nxt[0] = o[t][0, ob.ACCEL]  # row 0 starts a new episode here
        ref.append(nxt)
    for t in range(5):
        np.testing.assert_allclose(out[t][:, ob.ACCEL], ref[t], rtol=1e-6)
        others = [k for k in range(ob.OBS_DIM) if k != ob.ACCEL]
        np.testing.assert_array_equal(out[t][:, others], o[t][:, others])
    # a step in the raw entry: 1 - 0.75^k of it after k periods (the 3-period lag of β = 0.25)
    g = ob.DecelFilter(0.25)
    step = np.zeros((1, ob.OBS_DIM), np.float32)
    g(step)
    step[0, ob.ACCEL] = 1.0
    got = [float(g(step)[0, ob.ACCEL]) for _ in range(4)]
    np.testing.assert_allclose(got, [1 - 0.75 ** k for k in range(1, 5)], rtol=1e-6)
    for bad in (0.0, -0.1, 1.5, float("nan"), True, "0.25"):
        with pytest.raises(ValueError, match=r"accel_filter must be a number in \(0, 1\]"):
            ob.DecelFilter(bad)
    with pytest.raises(ValueError, match=r"episode_start must have shape \(2,\)"):
        f(o[0], episode_start=np.ones(3, dtype=bool))


@pytest.fixture(scope="module")
def filtered():
    """A briefly trained PPO behind DecelFilterVecEnv(β = 0.25) on 60-step episodes (several
    autoresets in a few hundred steps), as train.py's env.accel_filter builds it."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    from agents.vec_env import DecelFilterVecEnv, make_sb3_vec_env

    torch.set_num_threads(1)
    raw = make_sb3_vec_env(3, seed=4, preset="rig", scenario="random", max_episode_steps=60)
    norm = VecNormalize(NormalizedActionVecEnv(DecelFilterVecEnv(raw, 0.25)), clip_obs=5.0)
    model = PPO("MlpPolicy", norm, n_steps=64, batch_size=96, n_epochs=2, seed=4, device="cpu")
    model.learn(384)
    norm.training = False
    return model, norm


def test_filtered_export_follows_sb3_across_autoresets(filtered, tmp_path):
    """The exported policy with accel_filter, fed the env's raw observations, acts as SB3 does on
    the filtered, normalized ones it was trained on, step for step through autoresets; the
    filter is in the file (version 5), and SB3Policy applies it too."""
    from agents.vec_env import make_sb3_vec_env

    model, norm = filtered
    wrapped = norm.venv.venv  # DecelFilterVecEnv over the sim
    scaling = norm.venv.scaling
    exp = load_policy(from_sb3(model, norm, scaling, frame_stack=1, accel_filter=0.25).save(tmp_path / "f.npz"))
    with np.load(tmp_path / "f.npz") as z:
        assert int(z["format_version"]) == 5 and float(z["accel_filter"]) == 0.25
    assert exp.accel_filter == 0.25
    sb3 = SB3Policy(model, norm, scaling, accel_filter=0.25)
    # the raw env in lockstep with the wrapped one (same seed, same actions)
    raw = make_sb3_vec_env(3, seed=4, preset="rig", scenario="random", max_episode_steps=60)
    wrapped.seed(9), raw.seed(9)
    fobs, robs = wrapped.reset(), raw.reset()
    start, worst, worst_sb3, ends, lagged = np.ones(3, dtype=bool), 0.0, 0.0, 0, 0
    for _ in range(200):
        a, _ = model.predict(norm.normalize_obs(fobs), deterministic=True)
        ref = scaling.to_amps(np.clip(a, -1, 1))
        b, _ = exp.predict(robs, episode_start=start)
        c, _ = sb3.predict(robs, episode_start=start)
        worst = max(worst, float(np.max(np.abs(ref - b))))
        worst_sb3 = max(worst_sb3, float(np.max(np.abs(ref - c))))
        lagged += int(np.any(np.abs(fobs[:, ob.ACCEL] - robs[:, ob.ACCEL]) > 1e-3))
        wrapped.step_async(ref), raw.step_async(ref)
        (fobs, _, done, _), (robs, _, rdone, _) = wrapped.step_wait(), raw.step_wait()
        assert np.array_equal(done, rdone)
        start = done.copy()
        ends += int(done.sum())
    assert ends >= 6 and worst < 1e-5 and worst_sb3 < 1e-5
    assert lagged > 100  # the filter changed what the network saw: not a raw-vs-raw comparison


def test_accel_filter_fields_are_checked(filtered, tmp_path):
    model, norm = filtered
    p = from_sb3(model, norm, norm.venv.scaling, accel_filter=0.25).save(tmp_path / "f.npz")
    with pytest.raises(ValueError, match="a format_version 5 file needs accel_filter"):
        load_policy(_edited(p, tmp_path / "lost.npz", drop="accel_filter"))
    with pytest.raises(ValueError, match=r"zero.npz: accel_filter must be in \(0, 1\], got 0"):
        load_policy(_edited(p, tmp_path / "zero.npz", accel_filter=np.float64(0.0)))
    # no filter: the file stays version 3, without the field
    with np.load(from_sb3(model, norm, norm.venv.scaling).save(tmp_path / "raw.npz")) as z:
        assert int(z["format_version"]) == 3 and "accel_filter" not in z.files
    with pytest.raises(ValueError, match="accel_filter applies to the rig's 8-entry observation, not to 7"):
        ExportedPolicy([(np.zeros((1, 7)), np.zeros(1))], "tanh", np.zeros(7), np.ones(7), 5.0, 1e-8,
                       ActionScaling(), accel_filter=0.5)
