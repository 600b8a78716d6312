"""Small rclpy helpers: QoS profiles from parameter strings, a node spun in a thread."""

from typing import Any

from rclpy.qos import (DurabilityPolicy, HistoryPolicy, qos_profile_sensor_data, QoSProfile,
                       ReliabilityPolicy)

from sparse_enhance.errors import ConfigError

QOS_CHOICES = ('sensor_data', 'reliable', 'best_effort')


def qos_from_string(name: str, depth: int = 5) -> QoSProfile:
    """Build a subscription QoS profile from a parameter value.

    Args:
        name: 'sensor_data' (rclpy's qos_profile_sensor_data: best effort, volatile),
            'reliable' (reliable, volatile) or 'best_effort' (best effort, volatile).
        depth: History depth (keep last), >= 1.

    Returns:
        The QoS profile.

    Raises:
        ConfigError: For an unknown name or depth < 1.
    """
    if depth < 1:
        raise ConfigError(f'QoS depth must be >= 1, got {depth}')
    if name == 'sensor_data':
        profile = QoSProfile(**{k: getattr(qos_profile_sensor_data, k) for k in (
            'reliability', 'durability', 'history')}, depth=depth)
        return profile
    if name in ('reliable', 'best_effort'):
        return QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=depth, durability=DurabilityPolicy.VOLATILE,
            reliability=(ReliabilityPolicy.RELIABLE if name == 'reliable'
                         else ReliabilityPolicy.BEST_EFFORT))
    raise ConfigError(f'unknown QoS {name!r}; expected one of {", ".join(QOS_CHOICES)}')


def latched_qos(depth: int = 1) -> QoSProfile:
    """Return the reliable, transient-local QoS of latched topics such as /tf_static.

    Args:
        depth: History depth (keep last), >= 1.

    Returns:
        The QoS profile.
    """
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


class NodeSpinner:
    """Spin one node of a private context in a daemon thread (tools that watch a graph).

    Args:
        node: The rclpy node (created in ``context``).
        context: Its rclpy Context; :meth:`close` shuts it down.
    """

    def __init__(self, node: Any, context: Any) -> None:
        import threading

        from rclpy.executors import SingleThreadedExecutor
        self.node, self.context = node, context
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(node)
        self._thread = threading.Thread(target=self.executor.spin, daemon=True)
        self._thread.start()

    def close(self) -> None:
        """Stop spinning, destroy the node and shut its context down."""
        import rclpy
        self.executor.shutdown(timeout_sec=5.0)
        self._thread.join(timeout=5.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
