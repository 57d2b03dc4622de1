"""A first check on vcan0: python-can's socketcan interface and the project's codec, both ways."""

import sys

import can

from hil.icd.profile import icd_codec
from hil.icd.receiver import Receiver
from hil.icd.records import GyroRate

codec = icd_codec()
tx, rx = can.Bus(interface="socketcan", channel="vcan0"), can.Bus(interface="socketcan", channel="vcan0")
try:
    for seq in range(100):
        tx.send(codec.to_message(GyroRate(0.0, seq, (0.01 * seq, -0.02, 0.03)))[0])
        msg = rx.recv(1.0)
        assert msg is not None, f"frame {seq} not received"
        rec = Receiver(codec).accept(msg)
        assert isinstance(rec, GyroRate) and rec.seq == seq and msg.timestamp > 1e9, (rec, msg)
finally:
    tx.shutdown()
    rx.shutdown()
print("vcan0: 100 GYRO_RATE frames through socketcan, decoded, kernel-timestamped")
sys.exit(0)
