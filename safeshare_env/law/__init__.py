"""The shared-control law, compiled: one home per equation.

Bottom up (each module imports only the ones above it in this list):

- :mod:`.layout`: the one table of every store's columns and every constant's slot;
- :mod:`.regions`: the regions (5);
- :mod:`.reference`: the saturated reference (6); :mod:`.backstepping`: the controller (9), the
  Lyapunov function (13) and the choice of group; :mod:`.certificate`: the sampled-data
  certificate; :mod:`.observer`: the observer (10)-(12);
- :mod:`.switch`: the hysteresis switch (14), one inner period of the law;
- :mod:`.step`: ``K`` inner periods of a batch of envs (plant, actuator, margin, violations);
- :mod:`.entry`, :mod:`.stage`, :mod:`.output_stage`: the pass-through stages (the law's common
  case in bulk) and their direct entry;
- :mod:`.compiled`: the glue that packs an env and a law into these kernels' arrays.

Every function here is per env, with the batch as the caller's loop; the math is in
``docs/math.md``, the kernels' notes in ``docs/kernels.md``.
"""
