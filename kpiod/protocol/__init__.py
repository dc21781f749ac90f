"""kpiod.protocol: pure parse and encode of the bytes kpiod exchanges — no sockets, no clock.

- `a50_json`, `a50_serial`: the Water Linked A50 DVL (TCP JSON and serial), records in
  `dvl_records`, shared framing and counters in `dvl_stream`; `dvl_mounting` takes DVL velocities
  to the vehicle's centre of gravity.
- `mavlink`: MAVLink2 frames (pymavlink; every kpiod use of pymavlink goes through it).
- `dronecan`: DroneCAN esc.RawCommand frames for per-thruster setpoints.

Decoders never raise on bad input: they count it and, for the DVL, return a DvlError record.
"""
