# SPDX-License-Identifier: Apache-2.0
"""
cell: every node of the cell in one process, spun by one multi-threaded executor.

scanner, deformation_node, feature_node, density_server, trajectory_node, arm_sim,
coordinator and (``record:=true``) recorder. Parameters come from this package's
``config/cell.yaml`` (one ``ros__parameters`` section per node), then from the command line, which
wins: ``cell --ros-args -p objects:="['strip_40','strip_60']"``. A global ``-p`` reaches every
node that declares the name.

The density: the node ``cell`` has ``store_path`` (an experience store to serve; it must exist
and hold successful experiences, or the cell refuses to start and says why) and ``dataset``
(default: the shipped sweep of the paper's strips, pegflex_learning's ``data/paper_strips.npz``),
imported into a
fresh store under ``~/.cache/pegflex`` when ``store_path`` is empty. When the queue is done the
cell keeps serving until SIGINT, then shuts down in order and bounded (see :func:`shut_down`):
callbacks in flight are waited for (``shutdown_timeout``), then the nodes are closed.

One :class:`CellExecutor` (8 threads) spins every node. This package composes the cell: it
depends on every other pegflex package and none depends on it.
"""

import faulthandler
import functools
import os
import sys
import traceback
from typing import List, Optional

from pegflex_bringup.layout import scan_readers
from pegflex_bringup.store import CellRefused, prepare_store, share_file
from pegflex_common.executor import (CellExecutor, construct_node, init, spin_until_stopped,
                                     StartupRefused)
from pegflex_executor.coordinator_node import Coordinator
from pegflex_executor.recorder_node import Recorder
from pegflex_executor.trajectory_node import TrajectoryNode
from pegflex_learning.density_server import DensityServer
from pegflex_learning.shipped import dataset_path
from pegflex_learning.store import StoreRefused
from pegflex_model.deformation_node import DeformationNode
from pegflex_model.feature_node import FeatureNode
from pegflex_sim.arm_sim_node import ArmSim
from pegflex_sim.scanner_node import Scanner
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter

# Every node, in start order: servers first, the scanner last (launch/cell.launch.py: the same).
COMPONENTS: List[type] = [DeformationNode, FeatureNode, DensityServer, TrajectoryNode, ArmSim,
                          Coordinator, Scanner]


# [s] after shutdown_timeout, the longest the rest of the shutdown may take before the watchdog
# dumps the stacks and ends the process.
WATCHDOG_MARGIN = 5.0


class CellConfig(Node):
    """The node ``cell``: the cell-wide parameters, resolved before the other nodes start."""

    def __init__(self) -> None:
        super().__init__('cell')
        self.declare_parameter('store_path', '', ParameterDescriptor(
            description="experience store to serve; '' = the shipped dataset", read_only=True))
        self.declare_parameter('dataset', '', ParameterDescriptor(
            description="npz/CSV dataset for an empty store_path; '' = "
                        "pegflex_learning's data/paper_strips.npz", read_only=True))
        self.declare_parameter('record', False, ParameterDescriptor(
            description='also run the recorder (its output parameter names the bag)',
            read_only=True))
        self.declare_parameter('shutdown_timeout', 5.0, ParameterDescriptor(
            description='[s] on SIGINT, longest wait for the callbacks in flight before the '
                        'nodes are closed', floating_point_range=[FloatingPointRange(
                            from_value=0.0, to_value=600.0)]))

    def store(self) -> str:
        """Return the resolved experience store, as prepare_store does."""
        dataset = self.get_parameter('dataset').value or dataset_path()
        return prepare_store(self.get_parameter('store_path').value, dataset)


def with_default_params(args: Optional[List[str]]) -> List[str]:
    """Put this package's cell.yaml before the user's ROS arguments (theirs win)."""
    argv = list(sys.argv if args is None else args)
    return argv[:1] + ['--ros-args', '--params-file', share_file('config', 'cell.yaml'),
                       '--'] + argv[1:]


def build_nodes(config: CellConfig) -> List[Node]:
    """Construct every node of the cell; the density server gets the resolved store."""
    record = config.get_parameter('record').value
    components = ([Recorder] if record else []) + COMPONENTS
    try:
        store = config.store()
    except StoreRefused as err:
        raise CellRefused(str(err)) from None
    nodes: List[Node] = []
    for cls in components:
        if cls is DensityServer:
            try:
                nodes.append(construct_node(functools.partial(
                    cls, parameter_overrides=[Parameter('store_path', value=store)])))
            except StoreRefused as err:   # e.g. its rows differ from its counter
                raise CellRefused(str(err)) from None
            except StartupRefused as err:
                raise CellRefused(f'{cls.__name__}: {err}') from None
        else:
            # recording: the scanner waits for the recorder too (else cell.yaml's readers)
            overrides = ([Parameter('wait_for_nodes', value=scan_readers(record))]
                         if cls is Scanner and record else [])
            try:
                nodes.append(construct_node(functools.partial(
                    cls, parameter_overrides=overrides)))
            except StartupRefused as err:
                raise CellRefused(f'{cls.__name__}: {err}') from None
    return nodes


def spin_through_errors(executor: CellExecutor, logger) -> None:
    """
    Spin until shutdown; an error of the executor itself is logged and spinning goes on.

    Callbacks that raise are logged by the executor. SIGINT and SIGTERM end the spin with a
    KeyboardInterrupt (:func:`pegflex_common.executor.spin_until_stopped`, the context up);
    once the context is shut down the executor's complaints about it end the spin quietly.
    """
    while rclpy.ok(context=executor.context):
        try:
            spin_until_stopped(executor)
            return
        except (KeyboardInterrupt, ExternalShutdownException):
            raise
        except Exception:  # noqa: B902 - any node's bug must not stop the others
            if not rclpy.ok(context=executor.context):
                return
            logger.error('the executor raised; the cell goes on:\n' + traceback.format_exc())


def shut_down(executor: CellExecutor, nodes: List[Node], config: CellConfig,
              timeout: float) -> bool:
    """
    Stop the cell in order, bounded; return True when every callback had finished.

    1. The coordinator's worker stops (its waits end at once; the object in hand gets no
       outcome and is no experience), then nodes with a ``stop_motion()`` (arm_sim) stop what
       they drive at once; then the executor stops dispatching and waits up to ``timeout``
       seconds for the callbacks in flight.
    2. Every node is closed (the recorder writes its summary) and destroyed, scanner first,
       each on its own, so one failure does not keep the bag open.
    3. The context is shut down.
    Each step is logged. A callback still running after ``timeout`` is named with its stack.
    """
    log = config.get_logger()
    busy = executor.in_flight()
    log.info(f'cell stopping: waiting up to {timeout:g} s for {len(busy)} callback(s) '
             f'in flight {busy}')
    for node in nodes:
        if isinstance(node, Coordinator):
            node.close()  # first: a motion stopped below is then no outcome of the cell
    for node in nodes:
        if hasattr(node, 'stop_motion'):
            node.stop_motion()  # SIGINT leaves the context up: an insertion would go on
    finished = executor.shutdown(timeout_sec=timeout)
    if not finished:
        log.error(f'callbacks still running after {timeout:g} s: {executor.in_flight()}\n'
                  + executor.stacks())
    for node in reversed(nodes):
        try:
            if hasattr(node, 'close'):
                node.close()
            node.destroy_node()
        except Exception as err:  # noqa: B902 - the other nodes must still be closed
            log.error(f'closing {node.get_name()} failed: {err!r}')
    log.info(f'cell stopped: {len(nodes)} nodes closed')
    config.destroy_node()
    rclpy.try_shutdown()
    return finished


def main(args=None) -> int:
    init(with_default_params(args))  # pegflex's signal handling (a stop in order), not rclpy's
    try:        # the cell's own parameters (record, store_path, ...): refused as the nodes' are
        config = construct_node(CellConfig)
    except StartupRefused as err:
        rclpy.logging.get_logger('cell').fatal(f'cell refused to start: CellConfig: {err}')
        rclpy.try_shutdown()
        return 2
    nodes: List[Node] = []
    executor = CellExecutor(num_threads=8, report=config.get_logger().error)
    code = 0
    try:
        nodes = build_nodes(config)
        for node in nodes:
            executor.add_node(node)
        config.get_logger().info(f'cell ready: {len(nodes)} nodes in one process')
        spin_through_errors(executor, config.get_logger())
    except CellRefused as err:
        config.get_logger().fatal(f'cell refused to start: {err}')
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        timeout = config.get_parameter('shutdown_timeout').value
        # Last resort, should a teardown step or the interpreter's exit ever hang: print every
        # thread's stack and exit (code 1) rather than wait for a SIGKILL without a trace.
        faulthandler.dump_traceback_later(timeout + WATCHDOG_MARGIN, exit=True)
        finished = shut_down(executor, nodes, config, timeout)
    if not finished:
        # A stuck callback holds a pool thread, which interpreter exit would wait for forever:
        # everything is closed, so leave now.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code


if __name__ == '__main__':
    sys.exit(main())
