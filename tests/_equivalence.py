"""Shared check of the envs' contract that an n = 1 vector env is the single env."""
from __future__ import annotations

import numpy as np
import pytest


def assert_vector_n1_follows_single(single, vec, seed: int, steps: int, info_key, rel: float,
                                    stop_at_end: bool = False, action=None, each_step=None):
    """Reset both with ``seed``, step both with the same currents for ``steps`` steps: same
    observations, rewards, ends and ``info[key]`` (within ``rel``) for ``info_key``, one key or a
    sequence of keys.  ``action(rng)``: the command (default random currents, 0..8 A);
    ``each_step(info)``: a further check of the single env's info.  Returns the single env's last
    (terminated, truncated, info)."""
    keys = (info_key,) if isinstance(info_key, str) else tuple(info_key)
    o1, _ = single.reset(seed=seed)
    o2, _ = vec.reset(seed=seed)
    np.testing.assert_allclose(o1, o2[0], rtol=1e-6)
    rng = np.random.default_rng(0)
    t1 = tr1 = False
    i1 = None
    for k in range(steps):
        a = (rng.uniform(0, 8, 1) if action is None else action(rng)).astype(np.float32)
        o1, r1, t1, tr1, i1 = single.step(a)
        o2, r2, t2, tr2, i2 = vec.step(a[None])
        np.testing.assert_allclose(o1, o2[0], rtol=1e-5, atol=1e-6)
        assert r1 == pytest.approx(r2[0], rel=1e-9, abs=1e-12), f"reward at step {k}"
        assert [i1[q] for q in keys] == pytest.approx([i2[q][0] for q in keys], rel=rel)
        assert (t1, tr1) == (bool(t2[0]), bool(tr2[0]))
        if each_step is not None:
            each_step(i1)
        if stop_at_end and (t1 or tr1):
            break
    return t1, tr1, i1


def assert_sub_envs_follow_singles(vec, singles, seeds, steps: int, action) -> int:
    """``vec.reset(seed=seeds)`` and each single env reset with its seed, stepped with ``action(obs)``
    for ``steps`` steps across autoresets: every sub-env's observations and rewards are its single
    env's.  Returns the number of resets seen."""
    o, _ = vec.reset(seed=list(seeds))
    os_ = [e.reset(seed=s)[0] for e, s in zip(singles, seeds)]
    ended, resets = [False] * len(singles), 0
    for _ in range(steps):
        acts = np.stack([action(x) for x in os_])
        o, r, _, _, _ = vec.step(acts)
        for i, e in enumerate(singles):
            if ended[i]:  # the vector env's autoreset step: the single env starts its next episode
                os_[i], _ = e.reset()
                ended[i], resets = False, resets + 1
            else:
                os_[i], ri, ti, tri, _ = e.step(acts[i])
                assert ri == pytest.approx(r[i], rel=1e-9, abs=1e-12)
                ended[i] = ti or tri
            np.testing.assert_allclose(os_[i], o[i], rtol=1e-5, atol=1e-6)
    return resets
