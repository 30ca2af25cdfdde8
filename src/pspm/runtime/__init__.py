"""The real-time runtime: master and slave as separate processes over UDP.

``wire``: datagram format 3 (a Noise handshake, ChaCha20-Poly1305 data datagrams) and the key
rules.  ``session``: the handshake, the sessions and their replay windows (bad datagrams are
counted by reason and dropped, never raise).  ``ledger``: the caps on the energy credited from
the peer.  ``ring``: bounded statistics.  ``receiver``: the receiver rule per (session,
sequence) on top of ``pspm.network.classify``.  ``relay``: a UDP relay that applies a scenario's
channel model (the simulator's code) to real datagrams.  ``side``: one side's soft real-time
servo loop driving the same PSPM core and plant models as the simulator.  ``devices``: device
backends (``sim``, ``simhw``; ``openhaptics`` as an optional extra) and their watchdog.
``mujoco_side``: the slave as a MuJoCo VE at its varying rate (``pspm side slave`` with
``ve.engine = "mujoco"``).  ``packetlog``: each side's log of the packets it sent and received,
and the pair's loss figures and packets.csv from them.  ``realtime``: SCHED_FIFO, mlockall and
CPU pinning of a servo loop.  ``teleop``: the pair's directories merged into one ``Result``,
and free ports.  The commands (``pspm side``, ``pspm teleop``, ``pspm relay``: processes,
signals, the dashboard) are in ``pspm.apps``, above this package and ``pspm.dashboard``.
May import: pspm.schema, pspm.extras, pspm.parse, pspm.core, pspm.dynamics, pspm.network,
pspm.scenarios, pspm.sim (parameters and the run contract), pspm.analysis, pspm.plotting; never
pspm.dashboard, pspm.apps or the CLI.
"""
