"""Loopback Universal Robots controller emulator that the real ur_rtde client accepts.

There is no URSim here, so tests and demos run ur_rtde against this. One
module per part, as a controller has them:

- ``robot``: the UR5e and its controller (state, moves, faults) and the
  ur_rtde control script's register handshake;
- ``limits``: its answers to the IK and safety-limit queries;
- ``rtde``: RTDE protocol 2 on 30004;
- ``dashboard``: the dashboard server on 29999;
- ``server``: ``FakeURController``, the sockets (one listener per port,
  the script ports 30001-30003) and the connection faults;
- ``admin``: the JSON-lines admin channel (recorded commands, state, fault
  injection) and its client;
- ``process``: the emulator in a child process on a free 127.x.y.z address.

Run it with ``python -m hardware.fake_ur_controller``.
"""
