# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
What both node shells share: parameters, their two-phase update, diagnostics, shutdown.

:class:`NodeShell` is the rclpy ``Node`` both nodes derive from. It declares
the node's parameters from their specs, judges an update in two phases
(:meth:`NodeShell.stage_parameters` validates and builds everything, raising
ValueError to reject; :meth:`NodeShell.apply_parameters` then swaps it in),
serves ``~/set_parameters`` so that one request is one change, counts and
logs through a :class:`stereo_normal_ros.ros.reporting.Reporter`, publishes
a :class:`stereo_normal_ros.ros.reporting.DiagnosticReport` as a
``DiagnosticArray`` and logs its counters when it is destroyed.
"""

import collections
import sys
from typing import Callable, Mapping, Sequence

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import SetParametersResult
from rcl_interfaces.srv import SetParameters
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.exceptions import ParameterNotDeclaredException
from rclpy.node import Node
from rclpy.parameter import Parameter

from stereo_normal_ros.ros.parameter_spec import ParameterSpec
from stereo_normal_ros.ros.parameters import (
    coerced, declare_specs, parameter_value, parameter_values)
from stereo_normal_ros.ros.reporting import DiagnosticReport, Reporter, shutdown_line

__all__ = ['NodeShell']


class NodeShell(Node):
    """
    An rclpy node with declared parameter specs, a two-phase update and diagnostics.

    Parameters
    ----------
    node_name : str
        The node's name.
    specs : sequence of ParameterSpec
        Every parameter the node declares (per-camera ones with ``{camera}``).
    drop_noun : str
        What a dropped input is called in the log ('message', 'frame').
    **kwargs
        For ``rclpy.node.Node``.

    Attributes
    ----------
    default_name : str
        ``node_name`` (the name of its diagnostic status and shutdown line).
    reporter : Reporter
        The node's counters and log lines.
    declared : list of str
        The declared parameters' names, in order.
    camera_names : tuple of str
        The rig's cameras (the read-only ``camera_names``).

    """

    def __init__(self, node_name: str, specs: Sequence[ParameterSpec], *,
                 drop_noun: str = 'message', **kwargs: object) -> None:
        super().__init__(node_name, **kwargs)
        self.default_name = node_name
        self.reporter = Reporter(self.get_logger(), drop_noun=drop_noun, alive=self.context.ok,
                                 name=self.get_logger().name)
        self.declared = declare_specs(self, specs)
        self.camera_names = tuple(self.value('camera_names') or ())
        self._staged = None
        self._posted = collections.deque()
        self._diagnostics_pub = self.create_publisher(
            DiagnosticArray, '/diagnostics', 10,
            event_callbacks=PublisherEventCallbacks(use_default_callbacks=False))

    # -- parameters -------------------------------------------------------

    def value(self, name: str) -> object:
        """Return a declared parameter's value, None when it is not set."""
        return parameter_value(self, name)

    def parameter_values(self, changes: Sequence[Parameter] = ()) -> dict:
        """Return every declared parameter's value, with ``changes`` applied."""
        return parameter_values(self, self.declared, changes)

    def stage_parameters(self, values: Mapping[str, object]) -> object:
        """
        Validate the parameter values of an update; return what to apply.

        Raises ValueError (or TypeError) to reject the update, with the
        reason. Subclasses override it.
        """
        raise NotImplementedError

    def apply_parameters(self, staged: object) -> None:
        """Apply what :meth:`stage_parameters` returned. Subclasses override it."""
        raise NotImplementedError

    def accept_parameter_updates(self) -> None:
        """Judge parameter updates from now on (call once the handlers exist)."""
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._after_set_parameters)
        self._take_over_set_parameters_service()

    def set_values(self, values: Mapping[str, object]) -> SetParametersResult:
        """Set declared parameters to ``values`` in one atomic update (types as declared)."""
        return self.set_parameters_atomically([
            Parameter(name, Parameter.Type(self.describe_parameter(name).type), value)
            for name, value in values.items()])

    def _on_set_parameters(self, parameters: list) -> SetParametersResult:
        try:
            staged = self.stage_parameters(self.parameter_values(parameters))
        except (ValueError, TypeError) as exc:
            self.reporter.warn(f'parameter update rejected: {exc}')
            return SetParametersResult(successful=False, reason=str(exc))
        self._staged = (staged,)
        return SetParametersResult(successful=True)

    def _after_set_parameters(self, parameters: list) -> None:
        staged, self._staged = self._staged, None
        if staged is not None:
            self.apply_parameters(staged[0])

    def _take_over_set_parameters_service(self) -> None:
        """
        Serve ``~/set_parameters`` so that one request is judged as one change.

        rclpy sets the parameters of a request one by one, each checked
        against the others' old values, so moving a camera with ``ros2 param
        load`` (several parameters that are only consistent together) would
        fail. This handler first tries the whole request at once, atomically;
        if that is rejected, it falls back to one by one, as rclpy does. It
        also accepts an integer where a float is declared and an empty list
        for any list parameter (``ros2 param set ... []``).
        """
        # rclpy names it '<node name>/set_parameters' (relative to the namespace).
        name = f'{self.get_name()}/set_parameters'
        for service in self.services:
            if service.srv_name.lstrip('/').endswith(name):
                service.callback = self._serve_set_parameters
                return
        raise RuntimeError(f'the node has no {name} service to serve')

    def _serve_set_parameters(self, request: SetParameters.Request,
                              response: SetParameters.Response) -> SetParameters.Response:
        parameters = []
        for message in request.parameters:
            parameter = Parameter.from_parameter_msg(message)
            if self.has_parameter(parameter.name):
                declared = Parameter.Type(self.describe_parameter(parameter.name).type)
                parameter = coerced(parameter, declared)
            parameters.append(parameter)
        if len(parameters) > 1 and all(self.has_parameter(p.name) for p in parameters):
            together = self.set_parameters_atomically(parameters)
            if together.successful:
                response.results = [together] * len(parameters)
                return response
        for parameter in parameters:
            try:
                result = self.set_parameters_atomically([parameter])
            except ParameterNotDeclaredException as exc:
                result = SetParametersResult(successful=False, reason=str(exc))
            response.results.append(result)
        return response

    # -- work from other threads ------------------------------------------

    def post(self, function: Callable[[], object]) -> None:
        """Run ``function`` in the executor's thread soon (from any thread)."""
        self._posted.append(function)
        executor = self.executor
        if executor is None:
            return      # not spinning (yet): the next _run_posted picks it up
        try:
            # Thread-safe in every rclpy executor; wakes it up.
            executor.create_task(self._run_posted)
        except Exception:   # noqa: B902 - the node is going down; nothing to run it
            pass

    def _run_posted(self) -> None:
        while self._posted:
            self._posted.popleft()()

    # -- diagnostics and shutdown -----------------------------------------

    def start_diagnostics(self, publish: Callable[[], None]) -> None:
        """Call ``publish`` every ``diagnostics_period_s``."""
        self.create_timer(float(self.value('diagnostics_period_s')), publish)

    def publish_report(self, report: DiagnosticReport) -> None:
        """Publish ``report`` on ``/diagnostics`` as this node's status."""
        status = DiagnosticStatus(name=self.default_name, hardware_id='stereo_normal_ros',
                                  level=report.level, message=report.message)
        status.values = [KeyValue(key=k, value=str(v)) for k, v in report.values.items()]
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self._diagnostics_pub.publish(array)

    def counts(self) -> dict:
        """Return a copy of the node's counters."""
        return dict(self.reporter.counts)

    def shut_down(self) -> None:
        """Stop what the node runs besides callbacks (workers, threads); before destroy."""

    def destroy_node(self) -> None:
        """Stop the node's work, log the counters, then destroy the node."""
        self.shut_down()
        text = shutdown_line(self.counts())
        if self.context.ok():
            self.get_logger().info(text)
        else:   # after a signal the context is gone, and /rosout with it
            print(f'[{self.default_name}] {text}', file=sys.stderr)
        super().destroy_node()
