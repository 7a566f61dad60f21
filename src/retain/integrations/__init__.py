"""Adapters to other RL libraries. Each lives in its own module and needs its own extra:
:mod:`retain.integrations.sb3` (``pip install "retain[sb3]"``)."""
