"""The hub: pure group coordination (Algorithms 13-15) -- assignment, joint propositions, collisions.

:class:`hub.core.HubCore` is the state machine (plan reports in, hub commands
out); :mod:`hub.process` is the runtime's thin process shell around it.
"""
