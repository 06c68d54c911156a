"""Adapters to third-party RL libraries; each is imported on demand and none is needed by ``safeshare_env``.

- :mod:`safeshare_env.integrations.omnisafe`: an OmniSafe ``CMDP`` registered for the SafeShare ids
  (``import safeshare_env.integrations.omnisafe`` before ``omnisafe.Agent(...)``). It needs OmniSafe,
  installed as the README's section "OmniSafe" says (``pip install omnisafe`` cannot work next to
  Gymnasium 1.x); importing it without OmniSafe raises an ``ImportError`` with that recipe.
- :mod:`safeshare_env.integrations.rllib`: ``register()`` puts the SafeShare ids in RLlib's env
  registry, so its env runners (other processes) can make them (``pip install "ray[rllib]"``).
"""
