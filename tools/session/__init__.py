"""The tuning session: the one loop, its report, plots and the CANopen/Modbus runners."""
