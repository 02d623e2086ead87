"""MAVLink client protocols as pure state machines (no sockets, no clocks of their own).

Every machine follows :class:`~companion.protocols.base.Machine`: ``start(now)``,
``handle(msg, now)`` and ``poll(now)`` return the messages to send; ``deadline`` says when
``poll`` must be called next; ``done`` and ``outcome()`` give the result or raise its typed
error. :meth:`companion.connection.MavlinkConnection.run` drives one over a real link; tests
drive them with a fake clock.
"""
