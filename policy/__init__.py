"""policy package of uav-companion: Fast-RDPG, RDPG and DDPG, and the shipped policies.

The companion computer uses exactly::

    from policy import load_policy

    runner = load_policy("fast-rdpg-city")  # a shipped name, a .npz or a .pt checkpoint
    runner.reset()                          # at the start of a mission
    rho = runner.act(obs)                   # obs: (12,) from runner.contract.observe(...)
"""

from policy.checkpoint import PolicyRunner, load_policy

__all__ = ["PolicyRunner", "load_policy"]
