"""The simulated USBL receiver exposed as an EvoLogics S2C USBL modem's AT interface on TCP (127.0.0.1).

Each ping the simulator's receiver hears goes out as the modem would
report it: the beacon's instant message (``RECVIM``) and its direction
(``USBLANGLES``, measurement time = the ping's receive time on a modem clock
``clock_offset_s`` behind mission/Unix time), ``protocols/evologics_usbl.py``.
The driver (``auvgw driver usbl-evologics``) turns them back into pings.
"""

from __future__ import annotations

from protocols import evologics_usbl
from protocols.acoustic import UsblPing
from sim_vehicle.line_server import LineServer

MODEM_ADDRESS = 1  # the AUV's modem; beacons are address beacon_id + 2


class S2cEmulator(LineServer):
    """The modem's AT interface: the pings it reports, to every client (who send it nothing)."""

    def __init__(self, port: int = 0, clock_offset_s: float = 0.0) -> None:
        super().__init__(port)
        self.clock_offset_s = clock_offset_s

    def send_ping(self, ping: UsblPing, seq: int = 0, accuracy: float = 0.02) -> None:
        """One reception, as the modem reports it: the message, then its angles."""
        source = ping.beacon_id + 2
        message = evologics_usbl.beacon_message(ping.beacon_id, seq, ping.tx_time, ping.beacon_lat,
                                                ping.beacon_lon, ping.beacon_depth)
        modem_time = ping.rx_time - self.clock_offset_s
        self.send_raw(evologics_usbl.encode_recvim(source, MODEM_ADDRESS, message)
                      + evologics_usbl.encode_usblangles(modem_time + 0.05, modem_time, source, ping.azimuth,
                                                         ping.elevation, accuracy))
        self.sent += 1
