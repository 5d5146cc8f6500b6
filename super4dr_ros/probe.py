"""An in-process ROS probe: record topics and call Trigger services (tests, demo, benchmarks)."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any


class RosProbe:
    """A node of its own context with a single-threaded executor. Set the DDS environment before creating it."""

    def __init__(self, name: str = "super4dr_probe") -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self._rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._subscriptions: dict[str, Any] = {}

    def record(self, msg_type: type, topic: str, *, latched: bool = False) -> list[Any]:
        """A list that fills with every message of `topic` (reliable, keep all; `latched`: transient local, for
        topics that publish once, such as a map) while the probe spins."""
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        got: list[Any] = []
        qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
        self._subscriptions[topic] = self.node.create_subscription(msg_type, topic, got.append, qos)
        return got

    def matched(self, topic: str) -> int:
        """How many publishers a recorded topic's subscription is matched with (DDS has connected them: what is
        published from now on arrives; the graph's count_publishers can know of a publisher earlier)."""
        return self._subscriptions[topic].get_publisher_count()

    def spin_until(self, condition: Callable[[], bool], timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if condition():
                return True
            self.executor.spin_once(timeout_sec=0.05)
        return condition()

    def wait_diagnostics(self, need: dict[str, int], timeout_s: float) -> tuple[bool, dict[str, int]]:
        """Until the integer values `need` names reach their counts on /diagnostics (each the last one reported,
        by any node); whether they did, and the values seen."""
        from diagnostic_msgs.msg import DiagnosticArray

        seen = dict.fromkeys(need, 0)

        def note(msg: Any) -> None:
            for st in msg.status:
                for kv in st.values:
                    if kv.key in seen and kv.value.isdigit():
                        seen[kv.key] = int(kv.value)

        sub = self.node.create_subscription(DiagnosticArray, "/diagnostics", note, 10)
        try:
            ok = self.spin_until(lambda: all(seen[k] >= n for k, n in need.items()), timeout_s)
        finally:
            self.node.destroy_subscription(sub)
        return ok, seen

    def trigger(self, service: str, timeout_s: float = 10.0) -> Any:
        """Call a std_srvs/Trigger service; TimeoutError if it is not there or does not answer."""
        from std_srvs.srv import Trigger

        return self._call(Trigger, service, Trigger.Request(), timeout_s)

    def _call(self, srv_type: type, service: str, request: Any, timeout_s: float) -> Any:
        client = self.node.create_client(srv_type, service)
        try:
            if not client.wait_for_service(timeout_sec=timeout_s):
                raise TimeoutError(f"service {service} not available after {timeout_s} s")
            future = client.call_async(request)
            if not self.spin_until(future.done, timeout_s):
                raise TimeoutError(f"service {service} did not answer in {timeout_s} s")
            return future.result()
        finally:
            self.node.destroy_client(client)

    def set_parameter(self, node: str, name: str, value: Any, timeout_s: float = 10.0) -> Any:
        """`ros2 param set NODE NAME VALUE`: the rcl_interfaces/SetParametersResult (successful, reason)."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        request = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
        return self._call(SetParameters, f"{node}/set_parameters", request, timeout_s).results[0]

    def describe_parameter(self, node: str, name: str, timeout_s: float = 10.0) -> Any:
        """`ros2 param describe NODE NAME`: the rcl_interfaces/ParameterDescriptor."""
        from rcl_interfaces.srv import DescribeParameters

        request = DescribeParameters.Request(names=[name])
        return self._call(DescribeParameters, f"{node}/describe_parameters", request, timeout_s).descriptors[0]

    def get_parameter(self, node: str, name: str, timeout_s: float = 10.0) -> Any:
        """`ros2 param get NODE NAME`: the value (python)."""
        from rcl_interfaces.srv import GetParameters
        from rclpy.parameter import parameter_value_to_python

        request = GetParameters.Request(names=[name])
        return parameter_value_to_python(self._call(GetParameters, f"{node}/get_parameters", request,
                                                    timeout_s).values[0])

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)
