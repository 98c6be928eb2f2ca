"""The default reward ranks policies as the evaluation does: the return is minus the charged IAE."""
from __future__ import annotations

import numpy as np
import pytest

from baselines.pid import PaperPID
from mrb_gym import rollout
from mrb_gym.envs import MRBrakeEnv
from mrb_gym.envs.core import RewardConfig
from mrb_gym.scenarios import PAPER_TESTS


class Constant:
    """A constant coil current, A (0 A never brakes; 8 A stalls the wheel)."""

    def __init__(self, amps: float) -> None:
        self.amps, self.name = amps, f"{amps:g} A"

    def reset(self) -> None:
        pass

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return np.full((1,), self.amps, np.float32), None


def episode(env, policy, seed):
    """(return, summed slew cost, terminated) of one episode of ``policy`` in ``env``."""
    obs, _ = env.reset(seed=seed)
    policy.reset()
    ret, slew, last, start = 0.0, 0.0, 0.0, np.array([True])
    while True:
        a, _ = policy.predict(obs, episode_start=start)
        start = np.array([False])
        obs, r, term, trunc, info = env.step(a)
        ret += r
        slew += env.sim.reward_cfg.slew_weight / env.i_max * abs(info["command"] - last)
        last = info["command"]
        if term or trunc:
            return ret, slew, term


@pytest.mark.parametrize("preset", ["paper", "rig"])
def test_return_is_minus_charged_iae_and_ranks_like_it(preset):
    policies = [PaperPID(), Constant(0.0), Constant(2.5), Constant(3.5), Constant(8.0)]
    stalls = 0
    for name in ("paper-10kg-300rpm", "paper-15kg-700rpm"):
        sc = PAPER_TESTS[name]
        env = MRBrakeEnv(preset=preset, scenario=sc)
        returns, iaes = [], []
        for pol in policies:
            ret, slew, term = episode(env, pol, seed=4)
            tr = rollout.run(pol, sc, preset=preset, seed=4)
            assert term == tr.stalled
            stalls += term
            # the same trajectory: the return is exactly -IAE (rad) less the chattering term
            assert ret + slew == pytest.approx(-tr.charged_iae, rel=1e-9, abs=1e-6)
            returns.append(ret)
            iaes.append(tr.charged_iae)
        assert len(set(np.round(iaes, 3))) == len(iaes)  # distinct, so the orders are meaningful
        assert list(np.argsort(returns)[::-1]) == list(np.argsort(iaes))
    assert stalls >= 2  # constant 8 A stalls on both tests: that case is in the ranking


def test_a_stall_pays_for_the_rest_of_the_test():
    sc = PAPER_TESTS["paper-10kg-300rpm"]
    env = MRBrakeEnv(scenario=sc)
    ret, slew, term = episode(env, Constant(8.0), seed=0)
    assert term and env.sim.t < sc.duration - 1.0  # stalled well before the end
    charged = -(ret + slew)
    plain = float(np.sum(np.abs(rollout.run(Constant(8.0), sc, seed=0).speed - 31.42)) * 0.01)
    rest = (sc.duration - env.sim.t) * abs(env.sim.state.omega - sc.final_target)
    assert charged == pytest.approx(plain + rest, rel=1e-3)
    # and stalling is worse than the paper PID by a wide margin (it was better under the old reward)
    pid_ret, _, _ = episode(env, PaperPID(), seed=0)
    assert pid_ret > ret + 100.0


def test_saturated_shape_is_still_available_and_validated():
    env = MRBrakeEnv(scenario="paper-10kg-300rpm", reward=RewardConfig(kind="saturated"))
    env.reset(seed=0)
    _, r, *_ = env.step(np.array([0.0], np.float32))
    assert r == pytest.approx(-1.0, abs=1e-9)  # |e| = 96 rad/s > 10 rad/s: saturated
    with pytest.raises(ValueError, match="kind"):
        RewardConfig(kind="dense")
    with pytest.raises(ValueError, match="iae_scale"):
        RewardConfig(iae_scale=0.0)


@pytest.mark.parametrize("a,tau", [(12.0, 0.0), (12.0, 0.5), (0.0, 0.5)], ids=["e2", "e2+hold", "hold"])
@pytest.mark.parametrize("preset", ["paper", "rig"])
def test_shaping_changes_a_return_only_by_the_potentials_of_its_ends(preset, a, tau):
    # train.py's default reward: Φ = −(e²/(2a) + τ|e|) added as Φ(s') − Φ(s) (shaping_gamma 1).  Over an
    # episode it must telescope to Φ(s_T) − Φ(s_0) (Φ = 0 after a stall), so it cannot change the ranking.
    sc = PAPER_TESTS["paper-10kg-500rpm"]
    plain_env = MRBrakeEnv(preset=preset, scenario=sc)
    shaped_env = MRBrakeEnv(preset=preset, scenario=sc, reward=RewardConfig(shaping_decel=a, shaping_hold=tau))

    def phi(e):  # rad, minus the IAE still to come (a in rad/s², tau in s)
        return -(e * e / (2 * a) if a else 0.0) - tau * abs(e)

    shaped_env.reset(seed=2)
    e0 = shaped_env.sim.state.omega - shaped_env.sim.target  # rad/s, at the start of the episode
    assert e0 > 50.0
    plain, shaped, stalls = [], [], 0
    for pol in (PaperPID(), Constant(2.5), Constant(3.5), Constant(8.0)):
        ret0, _, term0 = episode(plain_env, pol, seed=2)
        ret1, _, term1 = episode(shaped_env, pol, seed=2)
        assert term0 == term1
        stalls += term1
        e_end = 0.0 if term1 else shaped_env.sim.state.omega - shaped_env.sim.target
        assert ret1 - ret0 == pytest.approx(phi(e_end) - phi(e0), rel=1e-9, abs=1e-6)
        plain.append(ret0)
        shaped.append(ret1)
    assert stalls == 1  # constant 8 A stalls: the Φ = 0 after a stall is in the sum
    # in other units of return (iae_scale 2 rad per unit) the shaping scales with the IAE
    half = MRBrakeEnv(preset=preset, scenario=sc, reward=RewardConfig(shaping_decel=a, shaping_hold=tau, iae_scale=2.0))
    ret1, slew, _ = episode(shaped_env, PaperPID(), seed=2)
    ret2, _, _ = episode(half, PaperPID(), seed=2)
    assert ret2 == pytest.approx((ret1 + slew) / 2 - slew, rel=1e-9, abs=1e-9)  # the slew term does not scale
    assert list(np.argsort(shaped)) == list(np.argsort(plain))


def test_current_weight_charges_the_square_of_the_relative_current():
    sc = PAPER_TESTS["paper-10kg-700rpm"]
    plain = MRBrakeEnv(scenario=sc)
    costly = MRBrakeEnv(scenario=sc, reward=RewardConfig(current_weight=0.1))
    ret0, _, term0 = episode(plain, Constant(4.0), seed=3)
    ret1, _, term1 = episode(costly, Constant(4.0), seed=3)
    assert not term0 and not term1
    # 2000 steps at 4 A of 8 A: 0.1 × 0.5² each
    assert ret1 - ret0 == pytest.approx(-0.1 * 0.25 * 2000, rel=1e-9)


@pytest.mark.parametrize("pol", [PaperPID(), Constant(8.0)], ids=["pid-dips", "8A-stalls"])
def test_undershoot_weight_charges_the_area_below_the_band_and_a_stall_for_the_rest(pol):
    # RewardConfig.undershoot_weight w: the return loses w·∫max(0, (1 − b)ω_d − ω) dt more (rad), the
    # dip below the target's band; on a stall its last value is charged for the rest of the test.
    sc = PAPER_TESTS["paper-10kg-300rpm"]
    w, band = 3.0, 0.01
    plain = MRBrakeEnv(preset="rig", scenario=sc)
    weighted = MRBrakeEnv(preset="rig", scenario=sc, reward=RewardConfig(undershoot_weight=w, undershoot_band=band))
    ret0, _, term0 = episode(plain, pol, seed=5)
    ret1, _, term1 = episode(weighted, pol, seed=5)
    tr = rollout.run(pol, sc, preset="rig", seed=5)
    assert term0 == term1 == tr.stalled
    below = np.maximum(0.0, (1 - band) * sc.final_target - tr.speed)
    area = float(below.sum() * 0.01)  # rad
    if tr.stalled:
        area += float(below[-1]) * (sc.duration - tr.t[-1])
    assert area > 1.0  # the rig PID dips ~4 % below 31.4 rad/s; the stall ends 31 rad/s below it
    assert ret1 - ret0 == pytest.approx(-w * area, rel=1e-9, abs=1e-6)
    with pytest.raises(ValueError, match="undershoot_band"):
        RewardConfig(undershoot_weight=1.0, undershoot_band=1.0)
    with pytest.raises(ValueError, match="undershoot_weight"):
        RewardConfig(undershoot_weight=-1.0)
