"""Node health on ``/diagnostics`` (diagnostic_msgs/DiagnosticArray), as robot monitors read it.

Every node of the package owns one :class:`Health`: once a second (a steady-clock timer, so it
also runs under ``use_sim_time`` before ``/clock`` moves) it publishes one DiagnosticStatus
named ``<node name>: health`` with

- ``level``: OK when ready and well, WARN while not ready or after a failed request, ERROR
  while something keeps the node from working (no ProMP, a broken weights file, an input
  publisher it cannot match), until the node says it is well again;
- ``message``: what the node is doing or what is wrong;
- ``values``: ``ready``, ``last_error`` (kept after recovery) and node-specific figures such as
  the timings of the latest request.

``rqt_robot_monitor`` and the diagnostic aggregator read this topic; the JSON status topics of
the nodes stay as they are. Methods may be called from any thread.
"""

import threading

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.qos import QoSProfile

#: The topic diagnostic_updater publishes on (absolute: one per system, not per namespace).
TOPIC = '/diagnostics'
#: Publishing period (s), diagnostic_updater's default.
PERIOD = 1.0
OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR


def _text(value):
    """Return a KeyValue value: floats with 6 significant digits, the rest as str."""
    if isinstance(value, float):
        return f'{value:.6g}'
    return str(value)


class Health:
    """The health of one node, published on ``/diagnostics`` every ``period`` seconds.

    Parameters
    ----------
    node : rclpy.node.Node
    period : float
        Seconds between publications (steady clock).
    """

    def __init__(self, node, period=PERIOD):
        self._node = node
        self._lock = threading.Lock()
        self._ready = False
        self._level = WARN
        self._message = 'starting'
        self._last_error = ''
        self._values = {}
        self._publisher = node.create_publisher(DiagnosticArray, TOPIC, QoSProfile(depth=10))
        self._timer = node.create_timer(period, self.publish,
                                        clock=Clock(clock_type=ClockType.STEADY_TIME))

    def ready(self, message='ready', **values):
        """Say the node is ready and well (level OK)."""
        with self._lock:
            self._ready, self._level, self._message = True, OK, message
            self._values.update(values)

    def ok(self, message, **values):
        """Say the latest work went well (level OK if ready); record ``values``."""
        with self._lock:
            self._level, self._message = (OK if self._ready else WARN), message
            self._values.update(values)

    def warn(self, reason, **values):
        """Say the latest work failed (level WARN until the next ok); keep it as last_error."""
        with self._lock:
            self._level, self._message, self._last_error = WARN, reason, reason
            self._values.update(values)

    def error(self, reason, **values):
        """Say the node cannot work (level ERROR until ready or ok); keep it as last_error."""
        with self._lock:
            self._level, self._message, self._last_error = ERROR, reason, reason
            self._values.update(values)

    def note(self, reason):
        """Keep ``reason`` as last_error without changing the level (a rejected input)."""
        with self._lock:
            self._last_error = reason

    def status(self):
        """Return the current DiagnosticStatus."""
        with self._lock:
            values = {'ready': self._ready, 'last_error': self._last_error, **self._values}
            return DiagnosticStatus(
                level=self._level, name=f'{self._node.get_name()}: health',
                message=self._message, hardware_id=self._node.get_fully_qualified_name(),
                values=[KeyValue(key=str(k), value=_text(v)) for k, v in values.items()])

    def publish(self):
        """Publish the status now (the timer calls this)."""
        msg = DiagnosticArray(status=[self.status()])
        msg.header.stamp = self._node.get_clock().now().to_msg()
        self._publisher.publish(msg)
