"""agents: controllers for ``CellRotation-v0``.

* :mod:`agents.policies` — the :class:`~agents.policies.Policy` interface and ``make_policy``
  (``expert``, ``noisy-expert``, ``naive``, ``random`` or a DQN checkpoint ``PATH.pt``);
* :mod:`agents.expert` — the mechanics-aware scripted expert, its noisy variant and the naive
  "push hard and slide" baseline;
* :mod:`agents.demos` — recording and loading demonstration datasets (prior knowledge);
* :mod:`agents.teleop` — human teleoperation in a pygame window;
* :mod:`agents.evaluate` — the paper's metrics over seeded episodes;
* :mod:`agents.dqn` — the deep Q-network trained in two steps with prior knowledge.

Submodules are imported on demand (torch only for :mod:`agents.dqn`).
"""
