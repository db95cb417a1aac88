"""The CiA 301 / 402 numbers the emulated drives speak, named once on the emulator's side.

Its own names, not the driver's (drivers/canopen/profile.py) nor canopen's State402: the two
sides of the HIL test share the standard, the EDS and the wire, so a number one side gets wrong
shows up as a failed exchange rather than agreeing with itself.
"""

from __future__ import annotations

# -- CiA 402 controlword commands as (mask, value), the fault-reset bit; statusword flags ---------
CMD_DISABLE_VOLTAGE = (0x02, 0x00)  # transitions 7, 9, 10, 12
CMD_QUICK_STOP = (0x06, 0x02)  # 7, 10 (not enabled), 11 (enabled)
CMD_SHUTDOWN = (0x07, 0x06)  # 2, 6, 8
CMD_SWITCH_ON = (0x0F, 0x07)  # 3, 5 (switch on / disable operation); 0x0F otherwise: enable operation
CW_FAULT_RESET = 0x80  # on its rising edge: transition 15
SW_VOLTAGE_ENABLED, SW_REMOTE = 0x10, 0x200
CST = 10  # modes of operation: cyclic synchronous torque; bit CST - 1 of 0x6502

# -- object indices ------------------------------------------------------------------------------
COMMUNICATION_PARAMETERS = range(0x1000, 0x2000)  # what NMT reset communication restores
CONSUMER_HEARTBEAT = 0x1016
RPDO_COMMUNICATION, RPDO_MAPPING, TPDO_COMMUNICATION, TPDO_MAPPING = 0x1400, 0x1600, 0x1800, 0x1A00
MAPPING_OBJECTS = (range(0x1600, 0x1800), range(0x1A00, 0x1C00))
ABORT_CONNECTION = 0x6007
ERROR_CODE = 0x603F
CONTROLWORD, STATUSWORD = 0x6040, 0x6041
MODES_OF_OPERATION, MODES_DISPLAY = 0x6060, 0x6061
POSITION_ACTUAL, VELOCITY_ACTUAL = 0x6064, 0x606C
TARGET_TORQUE, MAX_TORQUE, RATED_TORQUE, TORQUE_ACTUAL = 0x6071, 0x6072, 0x6076, 0x6077
ENCODER_RESOLUTION, GEAR_RATIO, FEED_CONSTANT = 0x608F, 0x6091, 0x6092
INTERPOLATION_PERIOD = 0x60C2
SUPPORTED_MODES = 0x6502

# -- CiA 301: COB-IDs, NMT, SDO abort codes, EMCY ------------------------------------------------
NMT_ID, SYNC_ID = 0x000, 0x080
EMCY_BASE, SDO_RESPONSE_BASE, SDO_REQUEST_BASE, HEARTBEAT_BASE = 0x080, 0x580, 0x600, 0x700
LSS_IDS = (0x7E4, 0x7E5)
COB_ID_INVALID, COB_ID_MASK = 0x80000000, 0x7FF  # bit 31 of a PDO's COB-ID: not valid
NMT_ENTER_PRE_OPERATIONAL, NMT_RESET_NODE, NMT_RESET_COMMUNICATION = 0x80, 0x81, 0x82
ABORT_RANGE, ABORT_NOT_MAPPABLE, ABORT_PDO_TOO_LONG = 0x06090030, 0x06040041, 0x06040042
ABORT_NO_OBJECT = 0x06020000
GENERIC_ERROR = 0x1000  # EMCY / 0x603F error code of a fault without a more specific one
HEARTBEAT_ERROR = 0x8130  # EMCY code: life guard or heartbeat error
GENERIC_ERROR_BIT, COMMUNICATION_ERROR_BIT = 0x01, 0x10  # error register 0x1001 bits 0 and 4
