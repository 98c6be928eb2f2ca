"""Gymnasium/SB3 conformance, single-vs-vector equivalence, seeding, bad input."""
from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from _equivalence import assert_sub_envs_follow_singles, assert_vector_n1_follows_single
from gymnasium.utils.env_checker import check_env

import mrb_gym
from agents.vec_env import make_sb3_vec_env
from mrb_gym.envs import MRBrakeEnv, MRBrakeVectorEnv
from mrb_gym.envs import observation as ob
from mrb_gym.scenarios import Scenario


@pytest.mark.parametrize("env_id", mrb_gym.ENV_IDS)
def test_check_env_gymnasium_and_sb3(env_id):
    from stable_baselines3.common.env_checker import check_env as sb3_check

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*symmetric and normalized.*")
        env = gym.make(env_id)
        check_env(env.unwrapped, skip_render_check=True)
        sb3_check(env.unwrapped, warn=False)
    # no step-count TimeLimit: the env ends the episode at the scenario's duration in seconds
    assert env.spec.max_episode_steps is None


@pytest.mark.parametrize("dt", [0.01, 0.005])
def test_time_limit_is_the_scenario_duration_in_seconds(dt):
    env = gym.make("MRBrake-v0", scenario="paper-10kg-700rpm", dt=dt)
    env.reset(seed=0)
    n, trunc = 0, False
    while not trunc:
        _, _, term, trunc, info = env.step(np.array([0.0], np.float32))
        n += 1
        assert not term
    assert n == round(20.0 / dt) and info["time"] == pytest.approx(20.0)
    venv = MRBrakeVectorEnv(num_envs=2, scenario="paper-10kg-700rpm", dt=dt)
    venv.reset(seed=0)
    for k in range(round(20.0 / dt)):
        _, _, _, trunc, _ = venv.step(np.zeros((2, 1)))
        assert trunc.all() == (k == round(20.0 / dt) - 1)


def _bang(obs):
    """Brake while above the target: a crude controller that ends episodes both ways on the randomized rig."""
    return np.array([8.0 if obs[ob.ERROR] > 0.02 else 0.5], np.float32)


@pytest.mark.parametrize("env_id", ["MRBrakeRig-v0", "MRBrakeRandomized-v0"])
def test_n1_vector_equals_single_across_autoresets(env_id):
    # noise and randomization on: the vector env must stay on the single env's random stream
    # through its NEXT_STEP autoresets (the reset step draws no sensor noise for the discarded step)
    single = gym.make(env_id, scenario="random", randomize=True)
    vec = MRBrakeVectorEnv(num_envs=1, scenario="random", randomize=True, preset=single.unwrapped.sim.nominal)
    o1, _ = single.reset(seed=11)
    o2, _ = vec.reset(seed=11)
    resets = 0
    for k in range(5000):
        a = _bang(o1)
        o1, r1, t1, tr1, i1 = single.step(a)
        o2, r2, t2, tr2, i2 = vec.step(a[None])
        np.testing.assert_allclose(o1, o2[0], rtol=1e-5, atol=1e-6)
        assert r1 == pytest.approx(r2[0], rel=1e-9, abs=1e-12) and (t1, tr1) == (bool(t2[0]), bool(tr2[0]))
        if t1 or tr1:
            resets += 1
            o1, i1 = single.reset()
            o2, r2, t2, tr2, i2 = vec.step(a[None])  # the autoreset step: first observation, reward 0
            np.testing.assert_allclose(o1, o2[0], rtol=1e-5, atol=1e-6)
            assert r2[0] == 0.0 and i1["scenario"] == i2["scenario"][0]
    assert resets >= 2


def test_seed_list_gives_each_sub_env_the_single_env_stream():
    seeds = [1, 2, 3]
    vec = MRBrakeVectorEnv(num_envs=3, preset="rig", scenario="random", randomize=True)
    singles = [MRBrakeEnv(preset="rig", scenario="random", randomize=True) for _ in seeds]
    resets = assert_sub_envs_follow_singles(vec, singles, seeds, 2500, _bang)  # across autoresets
    assert resets >= 3
    a, _ = MRBrakeVectorEnv(num_envs=3, scenario="random").reset(seed=[1, 2, 3])
    b, _ = MRBrakeVectorEnv(num_envs=3, scenario="random").reset(seed=[1, 99, 1000])
    np.testing.assert_array_equal(a[0], b[0])
    assert not np.allclose(a[1], b[1]) and not np.allclose(a[2], b[2])
    with pytest.raises(ValueError, match="one per sub-env"):
        vec.reset(seed=[1, 2])


def test_sensor_noise_has_a_stream_of_its_own():
    # the noise comes from a generator derived from the seed, so switching noise off leaves every
    # episode draw (scenario, randomization) as it was, and the same seed gives the same noise
    on, off = (MRBrakeEnv(preset="rig", scenario="random", randomize=True, noise=x) for x in (True, False))
    for seed in (0, 1, 2):
        i_on, i_off = on.reset(seed=seed)[1], off.reset(seed=seed)[1]
        assert i_on["target"] == i_off["target"] and on.sim.params == off.sim.params
    for _ in range(3):  # across episodes without a new seed too
        a, b = on.reset()[1], off.reset()[1]
        assert a["target"] == b["target"] and on.sim.params == off.sim.params
    m = [MRBrakeEnv(preset="rig").reset(seed=4)[1]["torque_measured"] for _ in range(2)]
    assert m[0] == m[1] != MRBrakeEnv(preset="rig").reset(seed=5)[1]["torque_measured"]


def test_reset_options_scenario_or_a_clear_error():
    env = MRBrakeEnv(scenario="random")
    _, info = env.reset(seed=0, options={"scenario": "paper-15kg-500rpm"})
    assert info["scenario"] == "paper-15kg-500rpm" and info["target"] == pytest.approx(52.37, abs=0.01)
    _, info = env.reset()
    assert info["scenario"] == "random"  # the option held for that episode only
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"scenaro": "paper-15kg-500rpm"})
    vec = MRBrakeVectorEnv(num_envs=2, scenario="random")
    _, info = vec.reset(seed=0, options={"scenario": "paper-10kg-300rpm"})
    assert list(info["scenario"]) == ["paper-10kg-300rpm"] * 2
    with pytest.raises(ValueError, match="unknown reset option"):
        vec.reset(options={"preset": "rig"})


def test_info_keys_are_the_same_in_single_vector_and_sb3_envs():
    from mrb_gym.envs.core import INFO_KEYS

    env = MRBrakeEnv()
    _, i0 = env.reset(seed=0)
    i1 = env.step(np.array([1.0], np.float32))[4]
    vec = MRBrakeVectorEnv(num_envs=2)
    _, v0 = vec.reset(seed=0)
    v1 = vec.step(np.ones((2, 1)))[4]
    sb3 = make_sb3_vec_env(2, seed=0)
    sb3.reset()
    sb3.step_async(np.ones((2, 1)))
    s1 = sb3.step_wait()[3]
    for info in (i0, i1, v0, v1, s1[0], s1[1]):
        assert set(info) == set(INFO_KEYS)


def test_string_action_is_refused():
    env = MRBrakeEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="numeric"):
        env.step("3")
    with pytest.raises(ValueError, match="numeric"):
        env.step(np.array(["3"]))


@pytest.mark.parametrize("env_id", mrb_gym.ENV_IDS)
def test_single_env_equals_vector_env_n1(env_id):
    single = gym.make(env_id)
    vec = gym.make_vec(env_id, num_envs=1, vectorization_mode="vector_entry_point")
    assert isinstance(vec.unwrapped, MRBrakeVectorEnv)
    assert_vector_n1_follows_single(single, vec, seed=7, steps=400, info_key="speed", rel=1e-10)


def _rollout(env, seed, steps=300):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for k in range(steps):
        obs, *_ = env.step(np.array([4.0 if obs[ob.ERROR] > 0 else 0.0], np.float32))
        out.append(obs)
    return np.array(out)


def test_same_seed_same_trajectory_other_seed_differs():
    env = gym.make("MRBrakeRandomized-v0")
    a, b, c = _rollout(env, 3), _rollout(env, 3), _rollout(env, 4)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_randomization_changes_the_plant_and_info_carries_truth():
    env = MRBrakeEnv(preset="rig", scenario="paper-10kg-300rpm", randomize=True)
    visc = set()
    for s in range(4):
        env.reset(seed=s)
        visc.add(round(float(env.sim.params.viscosity), 6))
    assert len(visc) == 4
    _, _, _, _, info = env.step(np.array([2.0], np.float32))
    for k in ("speed", "torque", "current", "temperature"):
        assert np.isfinite(info[k])


def test_action_saturates_like_the_driver():
    env = MRBrakeEnv(scenario="paper-10kg-300rpm")
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([100.0], np.float32))
    assert info["command"] == pytest.approx(env.i_max)
    _, _, _, _, info = env.step(np.array([-5.0], np.float32))
    assert info["command"] == 0.0


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_nan_or_inf_action_raises(bad):
    from mrb_gym.envs.core import check_action

    env = MRBrakeEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([bad], np.float32))
    venv = MRBrakeVectorEnv(num_envs=3)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match=r"NaN or infinite .* at flat index \[1\]"):  # names the sub-env
        venv.step(np.array([[1.0], [bad], [2.0]]))
    # every position of a batch is checked (the check sums in four lanes)
    for n in (1, 4, 7):
        for k in range(n):
            a = np.ones((n, 1))
            a[k] = bad
            with pytest.raises(ValueError, match=rf"at flat index \[{k}\]"):
                check_action(a, (n, 1))


def test_bad_arguments_have_clear_errors():
    with pytest.raises(ValueError, match="unknown scenario"):
        MRBrakeEnv(scenario="moon-landing")
    with pytest.raises(ValueError, match="unknown preset"):
        MRBrakeEnv(preset="fast")
    with pytest.raises(ValueError, match="dt"):
        MRBrakeEnv(dt=0.0)
    with pytest.raises(ValueError, match="shape"):
        e = MRBrakeEnv()
        e.reset(seed=0)
        e.step(np.array([1.0, 2.0]))
    with pytest.raises(ValueError, match="render_mode"):
        MRBrakeEnv(render_mode="human")


def test_paper_scenario_runs_to_truncation():
    env = gym.make("MRBrake-v0", scenario="paper-10kg-700rpm")
    obs, info = env.reset(seed=0)
    assert obs[ob.SPEED] * ob.SPEED_SCALE == pytest.approx(127.5, abs=0.01)
    assert obs[ob.TARGET] * ob.SPEED_SCALE == pytest.approx(73.31, abs=1e-3)
    n, trunc = 0, False
    while not trunc:
        obs, r, term, trunc, info = env.step(np.array([8.0 if obs[ob.ERROR] > 0 else 0.0], np.float32))
        n += 1
        assert not term
    assert n == 2000 and abs(info["speed"] - 73.31) < 1.0


def test_multistep_profile_changes_target():
    sc = Scenario("two-step", 120.0, (0.0, 5.0), (80.0, 50.0), 10.0, 10.0)
    env = MRBrakeEnv(scenario=sc)
    env.reset(seed=0)
    targets = [env.step(np.array([0.0], np.float32))[4]["target"] for _ in range(700)]
    assert targets[0] == 80.0 and targets[-1] == 50.0 and targets[499] == 50.0 and targets[498] == 80.0


def test_vector_env_autoreset_next_step():
    venv = MRBrakeVectorEnv(num_envs=4, max_episode_steps=5, scenario="random")
    venv.reset(seed=1)
    a = np.zeros((4, 1), np.float32)
    for k in range(4):
        _, _, term, trunc, _ = venv.step(a)
        assert not trunc.any()
    _, _, _, trunc, _ = venv.step(a)
    assert trunc.all()
    obs, r, term, trunc, info = venv.step(a)  # the reset step
    assert np.all(r == 0) and not trunc.any() and np.all(info["time"] == 0.0)


def test_sb3_vec_env_adapter_trains():
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_checker import check_env as sb3_check  # noqa: F401

    venv = make_sb3_vec_env(4, seed=0, max_episode_steps=50, scenario="random")
    obs = venv.reset()
    assert obs.shape == (4, ob.OBS_DIM)
    dones_seen = False
    for _ in range(60):
        venv.step_async(np.full((4, 1), 2.0, np.float32))
        obs, r, done, infos = venv.step_wait()
        if done.any():
            dones_seen = True
            k = int(np.flatnonzero(done)[0])
            assert infos[k]["terminal_observation"].shape == (ob.OBS_DIM,)
            assert infos[k]["TimeLimit.truncated"]
    assert dones_seen
    model = PPO("MlpPolicy", venv, n_steps=32, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(256)


def test_render_rgb_array_without_matplotlib_and_only_after_reset(monkeypatch):
    from gymnasium.error import ResetNeeded

    env = MRBrakeEnv(render_mode="rgb_array", dt=0.005)
    assert env.metadata["render_fps"] == 200  # one frame per control period
    with pytest.raises(ResetNeeded):
        env.render()
    with pytest.raises(ResetNeeded):
        env.step(np.array([1.0], np.float32))
    env.reset(seed=0)
    blank = env.render()
    for _ in range(2000):
        env.step(np.array([3.0], np.float32))
    # drawn in numpy, never through a matplotlib figure (which took 0.3-0.9 s a frame); the frame
    # time itself (~2 ms) is a benchmark figure (benchmarks/env_speed.py), not a timed test
    import mrb_gym.plotting as plotting

    def no_figure():
        raise AssertionError("render() must not build a matplotlib figure")

    monkeypatch.setattr(plotting, "_plt", no_figure)
    img = env.render()
    assert img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8
    assert (img != blank).any(axis=2).sum() > 500  # the traces were drawn


def test_parameter_file_loads_like_a_preset(tmp_path):
    from mrb_gym import presets

    p = presets.get_params("rig").replace(inertia=0.4, tau_coil=0.2)
    f = tmp_path / "my_rig.json"
    p.save(f)
    env = gym.make("MRBrake-v0", params=str(f))
    env.reset(seed=0)
    assert env.unwrapped.sim.nominal == p
    venv = gym.make_vec("MRBrake-v0", num_envs=2, vectorization_mode="vector_entry_point", preset=str(f))
    venv.reset(seed=0)
    assert venv.unwrapped.sim.nominal == p


def test_error_integral_integrates_only_near_the_target_and_unsaturated():
    dt, i_max, wd = 0.01, 8.0, 50.0  # band: max(10 % of 50, 2) = 5 rad/s
    z = 0.0
    for _ in range(100):  # 1 s at +1 rad/s, 4 A: integrates
        z = ob.integrate_error(z, wd + 1.0, wd, 4.0, i_max, dt)
    assert z == pytest.approx(1.0)
    assert ob.integrate_error(z, wd + 6.0, wd, 4.0, i_max, dt) == 0.0  # outside the band: reset
    assert ob.integrate_error(z, wd + 1.0, wd, 8.0, i_max, dt) == 0.0  # full current: anti-windup reset
    assert ob.integrate_error(z, wd - 1.0, wd, 0.0, i_max, dt) == 0.0  # brake off: reset
    z = 0.0
    for _ in range(10_000):
        z = ob.integrate_error(z, wd + 4.0, wd, 4.0, i_max, dt)
    assert z == ob.INTEGRAL_MAX  # clamped
    # the band's edge belongs to it; a command exactly at a saturation threshold counts as saturated
    lo, hi = ob.SATURATED * i_max, (1.0 - ob.SATURATED) * i_max
    assert ob.integrate_error(0.5, wd + 5.0, wd, 4.0, i_max, dt) == pytest.approx(0.55)
    assert ob.integrate_error(0.5, wd + 1.0, wd, lo, i_max, dt) == 0.0
    assert ob.integrate_error(0.5, wd + 1.0, wd, hi, i_max, dt) == 0.0
    # the vector form is the same rule, element by element: inside 10 % of the target but beyond
    # BAND_MIN (3 rad/s at 50 rad/s), at the edge, at the thresholds
    w = np.array([wd + 1.0, wd + 6.0, wd + 1.0, wd - 1.0, wd + 3.0, wd + 5.0, wd + 1.0, wd + 1.0])
    u = np.array([4.0, 4.0, 8.0, 0.0, 4.0, 4.0, lo, hi])
    got = ob.integrate_error(np.full(8, 0.5), w, np.full(8, wd), u, i_max, dt)
    np.testing.assert_allclose(got, [0.51, 0.0, 0.0, 0.0, 0.53, 0.55, 0.0, 0.0])
    want = [ob.integrate_error(0.5, float(a), wd, float(b), i_max, dt) for a, b in zip(w, u)]
    np.testing.assert_allclose(got, want)


def test_observation_tracker_matches_the_env():
    # the rig loop and the identification replay build observations with ObservationTracker; a
    # policy must see there exactly what it saw in training
    from mrb_gym.envs.core import BatchSim

    sim = BatchSim(1, preset="rig", scenario="paper-10kg-500rpm", scalar=True)
    rng = np.random.default_rng(3)
    sim.reset(rng)
    track = ob.ObservationTracker(sim.dt, sim.i_max)
    u, nonzero = 0.0, 0
    for k in range(1500):
        m = sim.meas
        o_track = track(m.speed, sim.target, u, m.current, m.torque)
        np.testing.assert_array_equal(sim.observe(), o_track)
        nonzero += o_track[ob.INTEGRAL] != 0
        # brake hard, then a P law around the target (unsaturated: the integral runs)
        e = m.speed - sim.target
        u = 8.0 if e > 5.0 else float(np.clip(2.7 + 0.8 * e, 0.5, 7.5))
        sim.step(u, rng)
    assert nonzero > 500


# --- the batched step against the scalar one, setting by setting --------------------------------
# The single env steps the scalar path of BatchSim and the vector env the array path: two codes for
# one plant and one reward.  Every reward term, the integrator's substeps, target switches within an
# episode and scenario overrides must agree step by step, including at a stall.
STAIRS = Scenario("stairs", 127.5, (0.0, 0.5, 1.2), (90.0, 60.0, 35.0), 10.0, 14.0)  # two switches within 1 s
THICK = Scenario("thick-fluid", 127.5, (0.0,), (60.0,), 10.0, 20.0, overrides=(("viscosity", 0.4),))


@pytest.mark.parametrize("kwargs", [
    dict(scenario="paper-10kg-300rpm", reward=mrb_gym.envs.core.RewardConfig(
        kind="saturated", current_weight=0.05, slew_weight=0.01, stall_penalty=50.0)),
    dict(scenario=STAIRS, substeps=2, reward=mrb_gym.envs.core.RewardConfig(shaping_decel=12.0, current_weight=0.02)),
    dict(scenario=STAIRS, preset="rig", randomize=True),
    dict(scenario=THICK, preset="rig", randomize=True),
    dict(scenario="paper-10kg-300rpm", preset="rig", reward=mrb_gym.envs.core.RewardConfig(
        undershoot_weight=3.0, shaping_hold=0.5)),
], ids=["saturated+current+slew", "stairs+substeps+shaping", "stairs-rig-randomized", "override-rig-randomized",
        "undershoot+hold"])
@pytest.mark.parametrize("policy", ["random", "full"])
def test_batched_step_equals_scalar_step_for_every_setting(kwargs, policy):
    stairs = kwargs["scenario"] is STAIRS

    def on_profile(info):  # the profile itself, not only the two paths' agreement
        assert info["target"] == STAIRS.target_at(info["time"] + 1e-9)

    t1, tr1, i1 = assert_vector_n1_follows_single(
        MRBrakeEnv(**kwargs), MRBrakeVectorEnv(num_envs=1, **kwargs), seed=5, steps=5000,
        info_key=[k for k in mrb_gym.envs.core.INFO_KEYS if k != "scenario"], rel=1e-9, stop_at_end=True,
        action=None if policy == "random" else (lambda rng: np.array([8.0])), each_step=on_profile if stairs else None)
    assert t1 or tr1
    if stairs:
        assert i1["target"] == 35.0 or t1  # the targets switched on the way (0.5 s, 1.2 s)
    if policy == "full" and kwargs["scenario"] == "paper-10kg-300rpm":
        assert t1  # the stall and its penalty (with the undershoot term's, for the rest) are in the comparison


def test_vector_sub_envs_that_end_apart_each_follow_their_single_env():
    # three sub-envs, own seeds, ending at different steps (one stalls at full current, one has a
    # shorter cap): an autoreset must restart only the sub-env that ended
    # multi-step targets: each sub-env switches its target at its own times
    n, seeds = 3, [3, 40, 500]
    # randomized: a restarted sub-env's plant constants are recomputed for it alone (the others keep theirs)
    singles = [MRBrakeEnv(scenario="multistep", preset="rig", randomize=True) for _ in range(n)]
    vec = MRBrakeVectorEnv(num_envs=n, scenario="multistep", preset="rig", randomize=True, max_episode_steps=700)
    obs = [s.reset(seed=x)[0] for s, x in zip(singles, seeds)]
    ov, _ = vec.reset(seed=seeds)
    ends: list[list[int]] = [[] for _ in range(n)]
    pending = [False] * n
    for k in range(1800):
        acts = np.array([[8.0], [2.0 if k % 50 < 25 else 6.0], [3.0]], np.float32)
        ov, rv, tv, trv, iv = vec.step(acts)
        for j, s in enumerate(singles):
            if pending[j]:  # the vector env's reset step for sub-env j
                obs[j], _ = s.reset()
                pending[j] = False
                assert rv[j] == 0.0 and iv["time"][j] == 0.0
            else:
                obs[j], r, t, tr, info = s.step(acts[j])
                assert iv["target"][j] == info["target"]
                steps = s.sim.steps
                if steps >= 700:
                    tr = True
                assert rv[j] == pytest.approx(r, rel=1e-9, abs=1e-12) and (t, tr) == (bool(tv[j]), bool(trv[j]))
                if t or tr:
                    pending[j] = True
                    ends[j].append(k)
            np.testing.assert_allclose(ov[j], obs[j], rtol=1e-5, atol=1e-6)
    assert all(len(e) >= 2 for e in ends) and len({e[0] for e in ends}) >= 2  # each ended twice, not together


def test_pooled_partial_resets_equal_direct_draws_of_the_same_episodes(monkeypatch):
    # with an int seed and n > 1 a partial reset takes its episodes from a pool drawn ahead; with a
    # pool of exactly the restart's size the pool draws what the direct path draws, so everything the
    # restarted and the running sims do after it must be the same, bit for bit
    from mrb_gym.envs import core

    monkeypatch.setattr(core, "POOL", 2)
    sims = [core.BatchSim(6, preset="rig", scenario="multistep", randomize=True) for _ in range(2)]
    sims[1]._poolable = lambda *a: False  # the direct path
    # the pool's scenarios one at a time, as the direct path draws them (the pool's own batch draw,
    # ``sample_many``, comes in another order: its distribution is tested on its own)
    for sim in sims:
        sim._scenarios = lambda rng, m, sim=sim: [sim._scenario(rng) for _ in range(m)]
    rngs = [np.random.default_rng(7), np.random.default_rng(7)]
    acts = np.random.default_rng(0).uniform(0.0, 8.0, (60, 6))
    for sim, rng in zip(sims, rngs):
        sim.reset(rng)
    outs = [[], []]
    for k in range(60):
        for j, (sim, rng) in enumerate(zip(sims, rngs)):
            if k in (10, 30):  # a restart of two sims, twice (the second refills the pool)
                sim.reset(rng, np.isin(np.arange(6), (1, 4) if k == 10 else (0, 5)))
            r, term = sim.step(acts[k], rng)
            outs[j].append((sim.observe(), r, term, sim.state.omega.copy(), sim.state.torque.copy(),
                            [sc.name for sc in sim.scenarios], sim.horizon.copy(), sim.target.copy()))
    assert sims[0]._pool is not None and sims[1]._pool is None
    for a, b in zip(*outs):
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x, y)
    assert [sc.times for sc in sims[0].scenarios] == [sc.times for sc in sims[1].scenarios]


def test_the_one_call_vector_step_equals_the_step_in_parts(monkeypatch):
    # on a step where no target can switch, BatchSim steps the plant, the clock, the reward, readings
    # and observation in one compiled call (_step_after_n); where one may, in parts with the switch
    # between them: forced into parts on every step, a sim must give the same, bit for bit
    from mrb_gym.envs import core

    sims = [core.BatchSim(6, preset="rig", scenario="multistep", randomize=True) for _ in range(2)]
    switch = core.BatchSim._switch_targets

    def parts_always(self):
        switch(self)
        self._quiet = 0.0  # (the next step too)

    monkeypatch.setattr(sims[1], "_switch_targets", parts_always.__get__(sims[1]))
    sims[1]._quiet = 0.0
    rngs = [np.random.default_rng(5), np.random.default_rng(5)]
    for sim, rng in zip(sims, rngs):
        sim.reset(rng)
    sims[1]._quiet = 0.0
    acts = np.random.default_rng(2).uniform(0.0, 8.0, (900, 6))
    fused = 0
    for k in range(900):
        fused += sims[0]._quiet >= 3.0  # (it is decremented before the test)
        outs = []
        for sim, rng in zip(sims, rngs):
            r, term = sim.step(acts[k], rng)
            outs.append((sim.observe(), r, term, *sim.state[:5], *sim.state.u_hist, sim.t, sim.target,
                         *sim.meas, sim.integral, sim.info()["command"]))
        for x, y in zip(*outs):
            np.testing.assert_array_equal(x, y)
    assert 300 < fused < 900  # both paths ran (the multistep tests switch targets within the 9 s)


def test_pooled_restarts_keep_the_cached_period_constants_those_of_the_parameters(monkeypatch):
    # a pooled restart writes the restarted sims' columns of the cached period constants (and drops the
    # cache when a dead time leaves its delay window): at every step the plant must step as it does with
    # constants computed afresh from the parameters; small pools, so restarts hit one pool several times
    from mrb_gym.envs import core
    from mrb_gym.plant import dynamics

    monkeypatch.setattr(core, "POOL", 5)
    sim = core.BatchSim(12, preset="rig", scenario="random", randomize=core.Randomization(dead_time=0.9))
    rng = np.random.default_rng(11)
    sim.reset(rng)
    acts = np.random.default_rng(1).uniform(0.0, 8.0, (200, 12))
    dropped = restarts = 0
    for k in range(200):
        if k % 7 == 3:  # one or two sims restart
            sim.restart(rng, np.unique(np.random.default_rng(k).integers(0, 12, 1 + k % 2)))
            restarts += 1
            dropped += (sim.dt, 1) not in sim.params._cache
        fresh = sim.params._replace_unchecked()  # the same parameters, an empty cache
        want = dynamics.step(sim.state, fresh, acts[k], sim.dt, 1)
        sim.step(acts[k], rng)
        for x, y in zip(sim.state[:5], want[:5]):
            np.testing.assert_array_equal(x, y)
    assert restarts == 29 and 0 < dropped < restarts  # both paths: columns written, and the cache dropped


@pytest.mark.parametrize("seed", [3, [3, 4, 5, 6, 7, 8]])
def test_a_vector_step_never_rewrites_the_infos_and_observations_it_returned(seed):
    # restarts write the sims' arrays in place: what earlier steps returned must stay as returned
    import copy

    vec = MRBrakeVectorEnv(num_envs=6, preset="rig", scenario="random", randomize=True, max_episode_steps=40)
    kept = [vec.reset(seed=seed)]
    frozen = copy.deepcopy(kept)
    acts = np.array([[8.0], [0.0], [3.0], [8.0], [5.0], [1.0]], np.float32)
    for k in range(150):  # ends at the 40-step cap, and stalls at 8 A: restarts on many steps
        kept.append(vec.step(acts if k % 7 else acts[::-1].copy()))
        frozen.append(copy.deepcopy(kept[-1]))
    for now, then in zip(kept, frozen):
        for a, b in zip(now, then):
            if isinstance(a, dict):
                for key in a:
                    np.testing.assert_array_equal(a[key], b[key], err_msg=key)
            else:
                np.testing.assert_array_equal(a, b)


def test_sample_many_draws_the_distribution_sample_draws():
    from mrb_gym.scenarios import RandomScenarioSampler, Scenario

    s = RandomScenarioSampler(multistep_prob=0.5, load_distribution="log-uniform")
    many = s.sample_many(np.random.default_rng(0), 4000)
    g = np.random.default_rng(1)
    one = [s.sample(g) for _ in range(4000)]
    for f in (lambda x: x.omega0, lambda x: np.log(x.load_mass), lambda x: len(x.times),
              lambda x: x.targets[0] / x.omega0, lambda x: x.targets[-1] / x.omega0, lambda x: x.times[-1]):
        a, b = np.array([f(x) for x in many]), np.array([f(x) for x in one])
        assert abs(a.mean() - b.mean()) < 4 * np.hypot(a.std(), b.std()) / np.sqrt(4000)  # same mean (4 sigma)
        assert a.min() >= 0.98 * b.min() - 1e-9 and a.max() <= 1.02 * b.max() + 1e-9  # same support
    # each test is a valid Scenario (the batch builds them unchecked: the checked constructor agrees)
    for x in many[:500]:
        assert Scenario(x.name, x.omega0, x.times, x.targets, x.load_mass, x.duration) == x
    with pytest.raises(ValueError, match="target_frac_range"):
        RandomScenarioSampler(target_frac_range=(0.2, 1.0))
    with pytest.raises(ValueError, match="duration must be > 8 s"):
        RandomScenarioSampler(multistep_prob=0.5, duration=8.0)


def test_pooled_restarts_take_fresh_episodes_and_a_full_reset_drops_the_pool():
    from mrb_gym.envs import core

    sim = core.BatchSim(8, preset="rig", scenario="random", randomize=True, noise=False)
    rng = np.random.default_rng(1)
    sim.reset(rng)
    seen = set()
    for k in range(3 * core.POOL // 2):  # across a refill
        sim.reset(rng, np.arange(8) == k % 8)
        seen.add((sim.scenarios[k % 8].omega0, float(sim.params.tau_coil[k % 8])))
        # the restarted sim holds its episode's fields and the state an episode starts from
        q = sim.nominal.replace(**{f: float(sim._arrays[f][k % 8]) for f in sim._per_env})
        c = core.dynamics.period_constants(q, sim.dt, 1)
        cached = sim.params._cache[(sim.dt, 1)] if (sim.dt, 1) in sim.params._cache else None
        if cached is not None:
            for a, b in zip(cached[3:14], c[3:14]):
                assert np.ndim(a) == 0 or a[k % 8] == pytest.approx(b, rel=1e-12)
        assert sim.state.omega[k % 8] == sim.scenarios[k % 8].omega0 and sim.steps[k % 8] == 0
        sim.step(np.full(8, 4.0), rng)
    assert len(seen) == 3 * core.POOL // 2  # no episode handed out twice
    sim.reset(rng)
    assert sim._pool is None


def test_vector_env_spaces_cap_and_reset_needed():
    from gymnasium import spaces
    from gymnasium.error import ResetNeeded

    vec = MRBrakeVectorEnv(num_envs=3, scenario="paper-10kg-700rpm", max_episode_steps=3000)
    assert vec.single_action_space == spaces.Box(0.0, 8.0, (1,), np.float32)
    assert vec.action_space.shape == (3, 1) and vec.observation_space.shape == (3, ob.OBS_DIM)
    assert vec.observation_space.dtype == np.float32
    with pytest.raises(ResetNeeded):
        vec.step(np.zeros((3, 1), np.float32))
    vec.reset(seed=0)
    # a cap beyond the scenario's 2000 steps leaves the time limit in seconds in charge
    for k in range(2000):
        _, _, term, trunc, _ = vec.step(np.zeros((3, 1), np.float32))
        assert trunc.all() == (k == 1999) and not term.any()


def test_scenario_overrides_reach_every_sim_of_a_batch():
    # one Generator for the batch (the fast, vectorized draw) must still apply a scenario's overrides
    vec = MRBrakeVectorEnv(num_envs=2, scenario=THICK)
    vec.reset(seed=0)
    assert np.all(np.asarray(vec.sim.params.viscosity) == 0.4)
    # and so must a scenario given at reset, with one stream or one per sub-env
    for seed in (0, [0, 1]):
        later = MRBrakeVectorEnv(num_envs=2, scenario="paper-10kg-700rpm", render_mode=None)
        later.reset(seed=seed, options={"scenario": THICK})
        assert np.all(np.asarray(later.sim.params.viscosity) == 0.4) and list(later.sim.names) == ["thick-fluid"] * 2
    plain = MRBrakeVectorEnv(num_envs=2, scenario="paper-10kg-700rpm")
    plain.reset(seed=0)
    assert np.all(np.asarray(plain.sim.params.viscosity) == 0.1)


def test_a_dead_time_override_fits_the_delay_line_or_is_refused_at_reset():
    slow = Scenario("slow-actuator", 127.5, (0.0,), (60.0,), 10.0, 20.0, overrides=(("dead_time", 0.5),))
    for env in (MRBrakeEnv(scenario=slow), MRBrakeVectorEnv(num_envs=2, scenario=slow)):
        env.reset(seed=0)
        for _ in range(100):  # made with the scenario, the env's delay line holds its 0.5 s
            env.step(np.full(env.action_space.shape, 8.0, np.float32))
    with pytest.raises(ValueError, match="slow-actuator.*dead_time override 0.5 s does not fit.*delay line of 0 periods of 0.01 s"):
        MRBrakeEnv(scenario="paper-10kg-300rpm").reset(seed=0, options={"scenario": slow})
    # what fits the line is accepted at reset, with the randomization's widest draw counted: the rig's
    # 0.04 s randomized ±30 % needs floor(5.2) + 2 = 7 slots, so 0.046 s (up to 0.0598 s) fits, 0.047 does not
    for randomize, fits, too_long in ((False, 0.049, 0.05), (True, 0.046, 0.047)):
        env = MRBrakeEnv(preset="rig", randomize=randomize)
        ok = Scenario("fits", 127.5, (0.0,), (60.0,), 10.0, 20.0, overrides=(("dead_time", fits),))
        env.reset(seed=0, options={"scenario": ok})
        env.step(np.array([8.0], np.float32))
        bad = Scenario("too-long", 127.5, (0.0,), (60.0,), 10.0, 20.0, overrides=(("dead_time", too_long),))
        with pytest.raises(ValueError, match=f"too-long.*{too_long:g} s.*of {5 if randomize else 4} periods"):
            env.reset(seed=0, options={"scenario": bad})


@pytest.mark.parametrize("value, ok", [(0.0, True), (0.999, True), (1.0, False), (-0.1, False), ("0.1", False)])
def test_randomization_half_widths_are_in_zero_one(value, ok):
    from mrb_gym.envs.core import Randomization

    if ok:
        assert dict(Randomization(viscosity=value).items()).get("viscosity", 0.0) == value
    else:
        with pytest.raises(ValueError, match="Randomization.viscosity"):
            Randomization(viscosity=value)


def test_substeps_refine_the_same_trajectory():
    # the env passes its substeps to the integrator: 2 substeps move a braking by far less than 0.5 %
    # of the speed, and towards the 8-substep reference
    def speeds(k):
        env = MRBrakeEnv(scenario="paper-10kg-500rpm", substeps=k, noise=False)
        env.reset(seed=0)
        return np.array([env.step(np.array([8.0 if t < 450 else 2.0], np.float32))[4]["speed"] for t in range(700)])

    w1, w2, w8 = speeds(1), speeds(2), speeds(8)
    assert 0 < np.max(np.abs(w2 - w1)) < 0.005 * np.max(w1)
    assert np.max(np.abs(w2 - w8)) < np.max(np.abs(w1 - w8))


def test_env_input_checks_name_the_problem():
    from mrb_gym.envs.core import check_action, noise_generator
    from mrb_gym.envs.vector import seeded_rngs

    env = MRBrakeEnv()
    with pytest.raises(ValueError, match="reset options must be a dict, got int"):
        env.reset(options=5)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action must be numeric .*got str"):
        env.step("3")
    with pytest.raises(ValueError, match=r"action must have shape \(1,\)"):
        env.step(np.zeros(2, np.float32))
    with pytest.raises(ValueError, match="not a finite"):
        env.step(np.array([np.inf]))
    # a flat action of the right size is the (n, 1) batch; NaN anywhere is refused
    assert check_action(np.arange(3.0), (3, 1)).shape == (3, 1)
    with pytest.raises(ValueError, match=r"action must have shape \(3, 1\)"):
        check_action(np.zeros(4), (3, 1))
    with pytest.raises(ValueError, match="NaN or infinite"):
        check_action(np.array([0.0, np.nan, 1.0]), (3, 1))
    # the time cap: an int >= 1
    MRBrakeVectorEnv(num_envs=1, max_episode_steps=1)
    for bad in (0, 1.5, -3):
        with pytest.raises(ValueError, match="max_episode_steps must be None"):
            MRBrakeVectorEnv(num_envs=1, max_episode_steps=bad)
    # a seed list: one int per sub-env, no bools
    with pytest.raises(ValueError, match="sequence of 2 ints"):
        seeded_rngs([True, 1], 2)
    with pytest.raises(ValueError, match="sequence of 2 ints"):
        seeded_rngs([1, 2, 3], 2)

    # a generator without a numpy SeedSequence still gets a reproducible noise stream (from one draw)
    class OwnSeeds(np.random.bit_generator.ISeedSequence):
        def __init__(self, s):
            self.s = s

        def generate_state(self, n_words, dtype=np.uint32):
            return np.random.SeedSequence(self.s).generate_state(n_words, dtype)

    a, b, c = (noise_generator(np.random.Generator(np.random.PCG64(OwnSeeds(s)))).random(4) for s in (3, 3, 4))
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_batchsim_arguments_are_checked_and_dicts_work():
    from mrb_gym.envs.core import BatchSim, Randomization, RewardConfig
    from mrb_gym.scenarios import RandomScenarioSampler

    BatchSim(1, dt=0.1, scalar=True)  # the longest control period allowed
    for kw, msg in ((dict(dt=0.11), "dt must be a control period in"), (dict(dt=0.0), "dt must"),
                    (dict(n=0), "n must be a positive int"), (dict(n=1.5), "n must"),
                    (dict(substeps=0), "substeps must be an int >= 1"), (dict(substeps=1.5), "substeps"),
                    (dict(sampler="random"), "sampler must be"), (dict(randomize="yes"), "randomize must"),
                    (dict(reward={"slew_wieght": 0.01}), "reward.*slew_wieght.*slew_weight"),
                    (dict(randomize={"viscocity": 0.1}), "randomize.*viscocity.*viscosity")):
        with pytest.raises(ValueError, match=msg):
            BatchSim(**{"n": 1, **kw})
    # plain dicts (config files, zoo env_kwargs) become the dataclasses
    sim = BatchSim(2, reward={"slew_weight": 0.01}, randomize={"viscosity": 0.2},
                   sampler=RandomScenarioSampler(load_range=(7.0, 7.0)), scenario="random")
    assert sim.reward_cfg == RewardConfig(slew_weight=0.01) and sim.randomization == Randomization(viscosity=0.2)
    sim.reset(np.random.default_rng(0))
    assert [s.load_mass for s in sim.scenarios] == [7.0, 7.0]  # the sampler given is the one used
    # "random" draws single steps, "multistep" profiles of 2 or more
    for mode, steps in (("random", {1}), ("multistep", {2, 3})):
        env = MRBrakeEnv(scenario=mode)
        seen = {len(env.reset(seed=s)[1] and env.sim.scenarios[0].targets) for s in range(8)}
        assert seen <= steps and seen


def test_log_uniform_loads_fill_the_light_end_and_bad_samplers_are_refused():
    """load_distribution = "log-uniform": the median load is the geometric mean of the range
    (10 kg in 5-20 kg, where uniform gives 12.5 kg) and half the draws fall below it; the default
    stream is unchanged (the reported suites stay the same scenarios)."""
    from mrb_gym.scenarios import RandomScenarioSampler, suite

    rng = np.random.default_rng(0)
    logu = RandomScenarioSampler(load_distribution="log-uniform")
    m = np.array([logu.sample(rng).load_mass for _ in range(4000)])
    assert 5.0 <= m.min() and m.max() <= 20.0
    assert abs(np.median(m) - 10.0) < 0.5 and 0.46 < np.mean(m < 10.0) < 0.54
    u = np.array([s.load_mass for s in suite(7, 4000)])
    assert abs(np.median(u) - 12.5) < 0.5 and 0.30 < np.mean(u < 10.0) < 0.37
    assert suite(7, 5) == suite(7, 5, RandomScenarioSampler(load_distribution="uniform"))
    for kw, msg in ((dict(load_distribution="normal"), "load_distribution must be one of"),
                    (dict(load_range=(0.0, 20.0)), "load_range must be 0 < low <= high"),
                    (dict(load_range=(20.0, 5.0)), "load_range must be")):
        with pytest.raises(ValueError, match=msg):
            RandomScenarioSampler(**kw)


def test_reward_config_fields_are_checked():
    from mrb_gym.envs.core import RewardConfig

    RewardConfig(error_scale=1.0, shaping_gamma=1.0, slew_weight=0.0)
    for kw in (dict(error_scale=0.0), dict(iae_scale=0.0), dict(shaping_gamma=1.5), dict(slew_weight=True),
               dict(current_weight=float("nan")), dict(stall_penalty=float("inf")), dict(shaping_decel=-1.0), dict(shaping_hold=-0.5),
               dict(stall_speed="1")):
        with pytest.raises(ValueError, match="RewardConfig"):
            RewardConfig(**kw)


@pytest.mark.parametrize("preset", ["rig"])
def test_noise_off_is_deterministic_and_on_is_not(preset):
    def obs(noise, seed):
        env = MRBrakeEnv(preset=preset, noise=noise, scenario="paper-10kg-500rpm")
        out = [env.reset(seed=seed)[0]]
        out += [env.step(np.array([3.0], np.float32))[0] for _ in range(50)]
        return np.array(out)

    np.testing.assert_array_equal(obs(False, 0), obs(False, 1))  # no sensor noise: the seed changes nothing
    assert not np.array_equal(obs(True, 0), obs(True, 1))


def test_error_integral_counts_only_unsaturated_commands_inside_the_band():
    # z integrates the error only inside the band and while the last command was not saturated
    # (within 1 % of i_max = 8 A of either end: below 0.08 A or above 7.92 A)
    z = ob.integrate_error(0.0, 41.0, 40.0, 4.0, 8.0, 0.01)
    assert z == pytest.approx(0.01)
    for cmd in (0.05, 7.95):
        assert ob.integrate_error(0.5, 41.0, 40.0, cmd, 8.0, 0.01) == 0.0
    assert ob.integrate_error(0.5, 41.0, 40.0, 0.1, 8.0, 0.01) == pytest.approx(0.51)
    assert ob.integrate_error(0.5, 45.0, 40.0, 4.0, 8.0, 0.01) == 0.0  # outside the 4 rad/s band
    zs = ob.integrate_error(np.array([0.5, 0.5, 0.5]), np.array([41.0, 41.0, 45.0]), np.full(3, 40.0),
                            np.array([4.0, 0.05, 4.0]), 8.0, 0.01)
    np.testing.assert_allclose(zs, [0.51, 0.0, 0.0])


def test_observation_is_scaled_and_clipped_to_its_box_in_both_paths():
    # entries beyond the Box (a 400 rad/s spike, an accel of 1e5 rad/s², an integral at its clamp) are
    # clipped to [LOW, HIGH] by the scalar and the batch path alike, and `out=` is filled in place
    raw = [(400.0, 0.0, 50.0, 9.0, -1.0, 80.0, 12.0), (60.0, 59.0, 50.0, 4.0, 2.0, 3.0, -0.4),
           (0.0, 10.0, 50.0, 0.0, 0.0, -20.0, -12.0)]
    want = []
    for w, wp, wd, u, i, t, z in raw:
        x = np.array([w / 150, wd / 150, (w - wd) / 10, (w - wp) / (0.01 * 50), u / 8, i / 8, t / 10, z / 2])
        want.append(np.clip(x, ob.LOW, ob.HIGH))
        got = ob.build_observation(w, wp, wd, u, i, t, z, 0.01, 8.0)
        np.testing.assert_allclose(got, want[-1], rtol=1e-6)
        assert got.dtype == np.float32
    cols = [np.array(c) for c in zip(*raw)]
    out = np.zeros((3, ob.OBS_DIM), np.float32)
    res = ob.build_observation(*cols, 0.01, 8.0, out=out)
    assert res is out
    np.testing.assert_allclose(out, np.array(want), rtol=1e-6)
    np.testing.assert_allclose(ob.build_observation(*cols, 0.01, 8.0), np.array(want), rtol=1e-6)
    assert np.any(np.array(want) == ob.HIGH) and np.any(np.array(want) == ob.LOW)  # both clips exercised
    # the error integral's clamp at ±INTEGRAL_MAX, scalar and batch
    assert ob.integrate_error(9.99, 41.0, 40.0, 4.0, 8.0, 0.5) == ob.INTEGRAL_MAX
    assert ob.integrate_error(-9.99, 39.0, 40.0, 4.0, 8.0, 0.5) == -ob.INTEGRAL_MAX
    np.testing.assert_array_equal(ob.integrate_error(np.array([9.99, -9.99]), np.array([41.0, 39.0]),
                                                     np.full(2, 40.0), np.full(2, 4.0), 8.0, 0.5),
                                  [ob.INTEGRAL_MAX, -ob.INTEGRAL_MAX])


def test_autoreset_episodes_follow_the_target_profile_from_its_start():
    # a restarted sub-env must arm its first target switch from t = 0 (the staircase switches at 0.5 s)
    vec = MRBrakeVectorEnv(num_envs=2, scenario=STAIRS, max_episode_steps=90)
    vec.reset(seed=0)
    restarts = 0
    for _ in range(400):
        _, _, _, trunc, info = vec.step(np.full((2, 1), 2.0, np.float32))
        restarts += int(trunc.sum())
        for j in range(2):
            assert info["target"][j] == STAIRS.target_at(info["time"][j] + 1e-9)
    assert restarts >= 6


def test_a_low_target_above_5_rad_s_still_detects_a_stall():
    # stall detection is for targets above 5 rad/s: 5.5 rad/s counts, the wheel stopped by full current stalls
    low = Scenario("low-target", 60.0, (0.0,), (5.5,), 10.0, 20.0)
    for env in (MRBrakeEnv(scenario=low), MRBrakeVectorEnv(num_envs=1, scenario=low)):
        env.reset(seed=0)
        ended = False
        for _ in range(2000):
            _, _, term, trunc, _ = env.step(np.full(env.action_space.shape, 8.0, np.float32))
            if np.any(term):
                ended = True
                break
        assert ended


def test_a_stop_to_standstill_is_not_a_stall():
    """A target at or below 5 rad/s (a stop to standstill) may take the wheel to rest: the episode
    runs to its time limit, where a live target ends it at the stall speed with the rest charged;
    the same in the single env and in each row of the vector env."""
    stop = Scenario("to-rest", 31.4, (0.0,), (0.0,), 10.0, 10.0)  # 300 rpm: 8 A stops the wheel
    live = Scenario("to-fifteen", 31.4, (0.0,), (15.0,), 10.0, 10.0)
    full = np.array([8.0], np.float32)
    for sc, stalls in ((stop, False), (live, True)):
        env = MRBrakeEnv(preset="paper", scenario=sc, noise=False)
        env.reset(seed=0)
        k, term, trunc = 0, False, False
        while not (term or trunc):
            _, r, term, trunc, info = env.step(full)
            k += 1
        assert term == stalls and trunc != stalls and info["speed"] < 1.0
        assert k < 1000 if stalls else k == 1000
    vec = MRBrakeVectorEnv(num_envs=2, preset="paper", scenario="paper", noise=False)
    vec.reset(seed=0, options={"scenario": stop})
    vec.sim.reset(vec._rng, np.array([False, True]), scenario=live)  # row 1: the live target
    ended = np.zeros(2, bool)
    for _ in range(999):
        _, r, term, trunc, _ = vec.step(np.full((2, 1), 8.0, np.float32))
        assert not term[0] and np.isfinite(r).all()
        ended |= term
    assert ended[1] and not ended[0]


def _step_big_batch(_=None) -> float:
    env = MRBrakeVectorEnv(num_envs=4096, preset="rig", scenario="random", randomize=True)
    env.reset(seed=0)
    for _ in range(5):
        _, r, *_ = env.step(np.full((4096, 1), 4.0, np.float32))
    return float(r.sum())


@pytest.mark.timeout(200)
def test_a_process_that_stepped_a_large_batch_can_still_fork():
    """The compiled kernels run on the calling thread only: after a 4096-sim step a forked child
    (multiprocessing's default start on Linux) steps the same batch to the same numbers. A kernel
    on numba's OpenMP threads made every such child terminate ("fork() called from a process
    already using GNU OpenMP") and the pool hang."""
    import multiprocessing as mp

    here = _step_big_batch()
    with mp.get_context("fork").Pool(1) as pool:
        res = pool.map_async(_step_big_batch, [0])
        assert res.get(timeout=120) == [here]
