"""The CiA 301 / 402 numbers the driver speaks, named once.

The controlword commands, statusword patterns and mode numbers are canopen's own (State402,
OperationMode), so the driver and the library that runs its state changes cannot disagree;
what canopen does not name (object indices, COB-ID bases, NMT commands) is named here.
"""

from __future__ import annotations

from canopen.profiles.p402 import OperationMode, State402

# -- CiA 402: controlword commands, statusword (mask, value) patterns, modes of operation ---------
CW_ENABLE_OPERATION = State402.CW_OPERATION_ENABLED
CW_QUICK_STOP = State402.CW_QUICK_STOP
CW_DISABLE_VOLTAGE = State402.CW_DISABLE_VOLTAGE
SW_OPERATION_ENABLED = State402.SW_MASK["OPERATION ENABLED"]
SW_FAULT_BIT = State402.SW_MASK["FAULT"][1]  # bit 3: Fault, or Fault reaction active
CST = OperationMode.CYCLIC_SYNCHRONOUS_TORQUE
CST_SUPPORTED = OperationMode.SUPPORTED["CYCLIC SYNCHRONOUS TORQUE"]  # its bit in 0x6502
PROFILE_402 = 402  # low 16 bits of the device type 0x1000

# -- object indices ------------------------------------------------------------------------------
DEVICE_TYPE = 0x1000
CONSUMER_HEARTBEAT = 0x1016  # .1: producer node id << 16 | timeout in ms
PRODUCER_HEARTBEAT = 0x1017  # ms
ABORT_CONNECTION = 0x6007  # the reaction to a lost master
CONTROLWORD, STATUSWORD = 0x6040, 0x6041
MODES_OF_OPERATION, MODES_DISPLAY = 0x6060, 0x6061
POSITION_ACTUAL, VELOCITY_ACTUAL = 0x6064, 0x606C  # increments, increments/s
TARGET_TORQUE, MAX_TORQUE, RATED_TORQUE, TORQUE_ACTUAL = 0x6071, 0x6072, 0x6076, 0x6077
ENCODER_RESOLUTION, GEAR_RATIO, FEED_CONSTANT = 0x608F, 0x6091, 0x6092  # .1 / .2 pairs
INTERPOLATION_PERIOD = 0x60C2  # .1 value, .2 power of ten
SUPPORTED_MODES = 0x6502

# -- CiA 301: COB-IDs (bases + node id), NMT commands and states ---------------------------------
NMT_ID, SYNC_ID = 0x000, 0x080
EMCY_BASE, SDO_RESPONSE_BASE, SDO_REQUEST_BASE, HEARTBEAT_BASE = 0x080, 0x580, 0x600, 0x700
LSS_IDS = (0x7E4, 0x7E5)
NMT_START, NMT_PRE_OPERATIONAL, NMT_RESET_COMMUNICATION = 0x01, 0x80, 0x82
HEARTBEAT_OPERATIONAL = 0x05  # the NMT state a heartbeat reports
SDO_DOWNLOAD_2_BYTES = 0x2B  # expedited download command specifier, 2 data bytes
