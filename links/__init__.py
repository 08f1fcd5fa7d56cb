"""The only I/O of the system: CAN, Zenoh and MAVLink adapters for asyncio.

The simulators use these adapters too (they speak the same links); they
never import the gateway's estimator or planner.
"""
