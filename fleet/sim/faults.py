"""Fault injection for one simulated vehicle.

The fields are plain attributes, set from any thread (the test's) while the simulator's loop
reads them: every write is a single attribute store, which is atomic under the GIL.
"""

from __future__ import annotations

import random
from dataclasses import dataclass, field


@dataclass
class Faults:
    """What is currently wrong with a vehicle's link or its autopilot.

    Attributes
    ----------
    link_cut
        Nothing goes in or out (radio out of range, cable pulled): heartbeats stop.
    packet_loss
        Probability in [0, 1] that a datagram is dropped, applied in each direction.
    ack_delay_s
        COMMAND_ACKs are sent this much later than the command is executed.
    command_delay_s
        COMMAND_LONG / COMMAND_INT are executed (and answered) this much after they arrive: a
        slow link or a busy autopilot. What the vehicle does meanwhile (a failsafe, a pilot's
        switch) comes first, and the command then acts on it.
    drop_acks
        Command ids (MAV_CMD) whose ACK is never sent; the command still takes effect.
    drop_next_ack
        Command ids whose *next* ACK only is lost (then the id leaves the set): a sender that
        resends gets the answer to the copy.
    refuse
        Command id -> MAV_RESULT answered instead of executing the command.
    switch_before
        Command id -> a mode the vehicle is switched to (:meth:`SimVehicle.take_over`) just
        as that command next arrives, ``switch_lead_s`` before it runs (then the id leaves the
        dict): a failsafe or another ground station striking while the command is on its way,
        which the command then undoes (a goto's DO_REPOSITION leaves any mode for GUIDED).
    switch_lead_s
        How long the mode of ``switch_before`` lasts before the command runs (SITL: 5-6 ms).
    dropped
        Datagrams lost so far (a counter, for tests to check that loss happened).
    """

    link_cut: bool = False
    packet_loss: float = 0.0
    ack_delay_s: float = 0.0
    command_delay_s: float = 0.0
    drop_acks: set[int] = field(default_factory=set)
    drop_next_ack: set[int] = field(default_factory=set)
    refuse: dict[int, int] = field(default_factory=dict)
    switch_before: dict[int, str] = field(default_factory=dict)
    switch_lead_s: float = 0.005
    seed: int = 0
    dropped: int = 0
    _rng: random.Random = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not 0.0 <= self.packet_loss <= 1.0:
            raise ValueError(f"packet_loss must be in [0, 1], got {self.packet_loss}")
        for name in ("ack_delay_s", "command_delay_s", "switch_lead_s"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        self._rng = random.Random(self.seed)

    def drops(self) -> bool:
        """Whether the next datagram (either direction) is lost."""
        lost = self.link_cut or (self.packet_loss > 0.0 and self._rng.random() < self.packet_loss)
        if lost:
            self.dropped += 1
        return lost

    def clear(self) -> None:
        """Back to a perfect link."""
        self.link_cut = False
        self.packet_loss = 0.0
        self.ack_delay_s = 0.0
        self.command_delay_s = 0.0
        self.drop_acks = set()
        self.drop_next_ack = set()
        self.refuse = {}
        self.switch_before = {}
