# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
What both node shells share: the lifecycle, parameters, their update, clock, diagnostics.

:class:`NodeShell` is the managed (lifecycle) rclpy node both nodes derive
from (``rclpy.lifecycle``: ``~/change_state``, ``~/get_state``,
``~/get_available_states``, ``~/get_available_transitions``). A shell says
what to build in :meth:`NodeShell.configure` (publishers through
``create_lifecycle_publisher``, subscriptions, services, handlers), what to
release in :meth:`NodeShell.release` and, optionally, what to do on
:meth:`NodeShell.activate`, :meth:`NodeShell.deactivate` and
:meth:`NodeShell.clock_jumped_back`; this class does the rest:

- ``configure`` reads the parameters and calls the shell's ``configure``; a
  ValueError fails the transition with the reason in the log, and whatever
  was created meanwhile is destroyed (the node stays ``unconfigured``).
- ``activate`` enables the lifecycle publishers and the diagnostics timer
  and sets :attr:`NodeShell.active`; the shells' data callbacks answer only
  while it is set. ``deactivate`` clears it, so nothing is published after it.
- ``cleanup`` destroys every entity ``configure`` created and calls
  ``release``; ``shutdown`` does the same from any state, and
  :attr:`NodeShell.finalized` then tells the run loop to end.
- ``~/change_state`` naming a transition id the current state does not have
  is answered with success = false and a warning (rclpy would raise out of
  the executor and end the process).
- ``autostart`` (read-only, default true): :meth:`NodeShell.start`
  configures and activates at once, raising ValueError when configuring fails.

It also declares the node's parameters from their specs, judges an update
in two phases (:meth:`NodeShell.stage_parameters` validates and builds
everything, raising ValueError to reject; :meth:`NodeShell.apply_parameters`
then swaps it in; while unconfigured every update is taken, and ``configure``
judges it), serves ``~/set_parameters`` so that one request is one change,
counts and logs through a :class:`stereo_normal_ros.ros.reporting.Reporter`
whose throttles run on the node's clock (simulated time with
``use_sim_time``), counts and logs a clock that jumps back (then calls
``clock_jumped_back``), publishes a
:class:`stereo_normal_ros.ros.reporting.DiagnosticReport` as a
``DiagnosticArray`` every ``diagnostics_period_s`` of that clock while
active, and logs its counters when it is destroyed.
"""

import collections
import itertools
import sys
from typing import Any, Callable, Mapping, Sequence

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import SetParametersResult
from rcl_interfaces.srv import SetParameters
from rclpy.client import Client
from rclpy.clock import Clock, ClockType, JumpThreshold, TimeJump
from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.exceptions import ParameterNotDeclaredException
from rclpy.lifecycle import LifecycleNodeMixin, LifecyclePublisher, LifecycleState
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.publisher import Publisher
from rclpy.service import Service
from rclpy.subscription import Subscription
from rclpy.timer import Timer

from stereo_normal_ros.ros.parameter_spec import ParameterSpec
from stereo_normal_ros.ros.parameters import (
    coerced, declare_specs, parameter_value, parameter_values)
from stereo_normal_ros.ros.reporting import DiagnosticReport, Reporter, shutdown_line

__all__ = ['NodeShell']

_SUCCESS = TransitionCallbackReturn.SUCCESS
_FAILURE = TransitionCallbackReturn.FAILURE
#: How often a node on simulated time looks for the first /clock message (steady time).
_CLOCK_WAIT_PERIOD_S = 1.0


class NodeShell(LifecycleNodeMixin, Node):
    """
    A managed rclpy node with declared parameter specs, a two-phase update and diagnostics.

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
    configured : bool
        Whether what ``configure`` builds exists (inactive or active).
    active : bool
        Whether the node processes and publishes (the ``active`` state).

    """

    def __init__(self, node_name: str, specs: Sequence[ParameterSpec], *,
                 drop_noun: str = 'message', **kwargs: Any) -> None:
        Node.__init__(self, node_name, **kwargs)
        self.default_name = node_name
        self.reporter = Reporter(self.get_logger(), drop_noun=drop_noun, clock=self.now_s,
                                 alive=self.context.ok, name=self.get_logger().name)
        self.declared = declare_specs(self, specs)
        self.camera_names = tuple(self.value('camera_names') or ())
        self.configured = False
        self.active = False
        self._built: list = []
        self._diagnostics_timer: Any = None
        self.configure_error = ''
        self._staged: tuple | None = None
        self._posted: collections.deque[Callable[[], object]] = collections.deque()
        LifecycleNodeMixin.__init__(self)
        self._guard_change_state()
        self._diagnostics_pub = self.create_lifecycle_publisher(
            DiagnosticArray, '/diagnostics', 10,
            event_callbacks=PublisherEventCallbacks(use_default_callbacks=False))
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._after_set_parameters)
        self._take_over_set_parameters_service()
        self._clock_jump = self.get_clock().create_jump_callback(
            JumpThreshold(min_forward=None, min_backward=Duration(nanoseconds=-1),
                          on_clock_change=False),
            post_callback=self._on_clock_jump)
        self._clock_wait = None
        clock = self.get_clock()
        if getattr(clock, 'ros_time_is_active', False) and clock.now().nanoseconds == 0:
            self.reporter.info('use_sim_time is true: waiting for the first /clock message '
                               '(/diagnostics and the throttles run on it)')
            self._clock_wait = self.create_timer(
                _CLOCK_WAIT_PERIOD_S, self._look_for_clock,
                clock=Clock(clock_type=ClockType.STEADY_TIME))

    def start(self) -> None:
        """
        Configure and activate the node when ``autostart`` is true (the shells' last step).

        Raises
        ------
        ValueError
            With the reason, when configuring fails (an invalid configuration).

        """
        if not self.value('autostart'):
            self.reporter.info('autostart is false: unconfigured, waiting for a lifecycle '
                               'manager (or ros2 lifecycle set)')
            return
        try:
            configured = self.trigger_configure() == _SUCCESS
            if configured:
                self.trigger_activate()
        except Exception:   # noqa: B902 - re-raised unless a signal caused it
            # A signal shuts the context down at once, and the transition's
            # event cannot be published: the shutdown the user asked for.
            if self.context.ok():
                raise
            return
        if not configured and self.context.ok():
            raise ValueError(self.configure_error)

    # -- what a shell says (its lifecycle hooks) --------------------------

    def configure(self, values: Mapping[str, Any]) -> None:
        """Build what the parameter ``values`` describe; raise ValueError to fail."""
        raise NotImplementedError

    def release(self) -> None:
        """Stop and drop what :meth:`configure` built besides ROS entities (workers)."""

    def activate(self) -> None:
        """Start what runs only while active (after the publishers are enabled)."""

    def deactivate(self) -> None:
        """Stop what runs only while active."""

    def clock_jumped_back(self) -> None:
        """Forget what the old time held (a synchroniser, windows); while configured."""

    # -- the lifecycle transitions -----------------------------------------

    @property
    def state(self) -> str:
        """Return the lifecycle state's label ('unconfigured', 'active', ...)."""
        return self._state_machine.current_state[1]

    @property
    def finalized(self) -> bool:
        """Return whether the node has been shut down (the process may end)."""
        return self.state == 'finalized'

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Read and validate the parameters, build what they describe; fail with the reason."""
        before = self._entity_ids()
        self.configure_error = ''
        try:
            self.configure(self.parameter_values())
            self._diagnostics_timer = self.create_timer(
                float(self.value('diagnostics_period_s')), self.publish_diagnostics,
                autostart=False)
        except (ValueError, TypeError) as exc:
            self.configure_error = str(exc)
            self._built = self._new_entities(before)
            self._release()
            self.reporter.error(f'configure failed: {exc}')
            return _FAILURE
        self._built = self._new_entities(before)
        self.configured = True
        self.reporter.info('configured')
        return super().on_configure(state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Enable the publishers and the diagnostics timer; start processing."""
        result = super().on_activate(state)
        self.active = True
        self.activate()
        self._diagnostics_timer.reset()
        self.reporter.info('activated')
        return result

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop processing and publishing; keep everything configure built."""
        self._deactivate()
        self.reporter.info('deactivated')
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Release what configure built."""
        self._release()
        self.reporter.info('cleaned up')
        return super().on_cleanup(state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Deactivate and release whatever the state ``state`` holds; then finalized."""
        if self.active:
            self._deactivate()
            super().on_deactivate(state)
        self._release()
        self.reporter.info(f'shut down from {state.label}')
        return super().on_shutdown(state)

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Release everything after a transition raised; back to unconfigured."""
        if self.context.ok():   # else a signal shut the context down meanwhile
            self.reporter.error(f'a transition from {state.label} failed; releasing everything')
        if self.active:
            self._deactivate()
            super().on_deactivate(state)
        self._release()
        return _SUCCESS

    def _deactivate(self) -> None:
        self.active = False
        if self._diagnostics_timer is not None:
            self._diagnostics_timer.cancel()
        self.deactivate()

    def _entity_ids(self) -> set:
        return {id(e) for e in itertools.chain(self.publishers, self.subscriptions,
                                               self.services, self.timers, self.clients)}

    def _new_entities(self, before: set) -> list:
        return [e for e in itertools.chain(self.publishers, self.subscriptions, self.services,
                                           self.timers, self.clients) if id(e) not in before]

    def _release(self) -> None:
        """Run the shell's :meth:`release` (threads stop), then destroy what configure built."""
        self.configured = False
        self.active = False
        # Threads of the handlers (the matcher's) may still publish: stopped first.
        self.release()
        built, self._built, self._diagnostics_timer = self._built, [], None
        for entity in built:
            if isinstance(entity, LifecyclePublisher):
                self.destroy_lifecycle_publisher(entity)
            elif isinstance(entity, Publisher):
                self.destroy_publisher(entity)
            elif isinstance(entity, Subscription):
                self.destroy_subscription(entity)
            elif isinstance(entity, Service):
                self.destroy_service(entity)
            elif isinstance(entity, Timer):
                self.destroy_timer(entity)
            elif isinstance(entity, Client):
                self.destroy_client(entity)

    def _guard_change_state(self) -> None:
        """
        Refuse a ``~/change_state`` request for a transition id the state does not have.

        rclpy answers an unknown label with success = false, but an id that
        is not a transition of the current state (``{transition: {id: 2}}``,
        cleanup, while unconfigured) raises from the service callback, out of
        the executor: one bad request would end the process with a traceback.
        Such a request is answered with success = false and a warning.
        """
        service = self._service_change_state
        serve = service.callback

        def guarded(request: Any, response: Any) -> Any:
            transition = request.transition
            if not transition.label:
                available = {t[0]: t[1] for t in self._state_machine.available_transitions}
                if transition.id not in available:
                    offered = ', '.join(f'{i} {label}' for i, label in sorted(available.items()))
                    self.reporter.warn(f'change_state refused: no transition id {transition.id} '
                                       f'from {self.state} (its transitions: {offered})')
                    response.success = False
                    return response
            return serve(request, response)
        service.callback = guarded

    def inactive(self, response: Any, what: str) -> Any:
        """Fill a Trigger-like ``response``: ``what`` is refused while not active."""
        response.success = False
        response.message = f'inactive: the node is {self.state}; {what} needs it active'
        return response

    # -- the clock ----------------------------------------------------------

    def now_s(self) -> float:
        """Return the node's clock in seconds (simulated time with ``use_sim_time``)."""
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_clock_jump(self, jump: TimeJump) -> None:
        """Reset what the old time held, then count and log the jump (a bag that loops)."""
        if self.configured:
            self.reporter.guarded(self.clock_jumped_back)
        self.reporter.counts['clock_jumps_back'] += 1
        self.reporter.warn(
            f'the clock jumped back by {-jump.delta.nanoseconds * 1e-9:.3f} s (a bag '
            f'replayed again?): starting afresh (jump {self.reporter.counts["clock_jumps_back"]})')

    def _look_for_clock(self) -> None:
        if self.get_clock().now().nanoseconds == 0:
            return
        self.reporter.info(f'first /clock message: simulated time {self.now_s():.3f} s')
        if self._clock_wait is not None:
            self.destroy_timer(self._clock_wait)
        self._clock_wait = None

    # -- parameters -------------------------------------------------------

    def value(self, name: str) -> Any:
        """Return a declared parameter's value, None when it is not set."""
        return parameter_value(self, name)

    def parameter_values(self, changes: Sequence[Parameter] = ()) -> dict:
        """Return every declared parameter's value, with ``changes`` applied."""
        return parameter_values(self, self.declared, changes)

    def stage_parameters(self, values: Mapping[str, Any]) -> Any:
        """
        Validate the parameter values of an update; return what to apply.

        Raises ValueError (or TypeError) to reject the update, with the
        reason. Subclasses override it.
        """
        raise NotImplementedError

    def apply_parameters(self, staged: Any) -> None:
        """Apply what :meth:`stage_parameters` returned. Subclasses override it."""
        raise NotImplementedError

    def set_values(self, values: Mapping[str, Any]) -> SetParametersResult:
        """Set declared parameters to ``values`` in one atomic update (types as declared)."""
        return self.set_parameters_atomically([
            Parameter(name, Parameter.Type(self.describe_parameter(name).type), value)
            for name, value in values.items()])

    def _on_set_parameters(self, parameters: list) -> SetParametersResult:
        if not self.configured:
            return SetParametersResult(successful=True)    # configure judges them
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

    def report(self) -> DiagnosticReport:
        """Return the node's /diagnostics status (while configured). Subclasses override it."""
        raise NotImplementedError

    def publish_diagnostics(self) -> None:
        """Publish :meth:`report` on ``/diagnostics`` (only while active)."""
        if self.active:
            self.publish_report(self.report())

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

    def destroy_node(self) -> None:
        """Release what the node built, log the counters, then destroy the node."""
        if self.configured:
            self._deactivate()
            self._release()
        text = shutdown_line(self.counts())
        if self.context.ok():
            self.get_logger().info(text)
        else:   # after a signal the context is gone, and /rosout with it
            print(f'[{self.default_name}] {text}', file=sys.stderr)
        self._clock_jump.unregister()
        super().destroy_node()
        # The state machine holds the rcl node: without this it stays in the graph.
        self._state_machine.destroy_when_not_in_use()
