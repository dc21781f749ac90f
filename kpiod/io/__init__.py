"""The shell's I/O (docs/daemon.md): non-blocking transports that never raise into the loop —
``tcp_client``, ``serial_port`` (both on ``stream``), ``udp_link``, ``can_bus``,
``control_socket`` — their counters (``status``), the links a config names (``links``), and
the process set-up around them: MAVLink2 ``signing``, ``realtime`` priority and memory, the
``journal`` logger."""
