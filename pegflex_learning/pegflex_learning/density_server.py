# SPDX-License-Identifier: Apache-2.0
"""
density_server: the learned density behind get_control_point, add_experience, info.

Executor (standalone process): pegflex_common's :class:`CellExecutor` with the query services
``inline``: get_control_point and get_density_info are answered in the executor's own thread,
because handing a call to a pool thread (two thread wake-ups and the GIL passed between them)
costs about as much as a query itself; add_experience and the recompression timer run in the
pool. A query whose density must first be rebuilt (an insert made the last one stale: tens of
ms at 100k particles) goes to the pool too (``inline_if``), so the executor's thread goes on
taking inserts off the wire. An insert that arrives while an inline query is answered waits
for that one query at most, then commits in the pool while further queries are answered (a
snapshot is immutable, and neither waits for the other: LiveDensity); inserts arriving
together are committed in one transaction (LiveDensity.record's group commit).
"""

import collections
import os
import sys
import threading
import time
from typing import Collection, Optional

from pegflex_common.executor import (bound_teardown, CellExecutor, construct_node, init,
                                     spin_until_stopped, StartupRefused,
                                     validate_start_parameters)
from pegflex_common.qos import SERVICE_QOS
from pegflex_msgs.srv import AddExperience, GetControlPoint, GetDensityInfo
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
import rclpy
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from .conversions import (experience_from_request, fill_add_rejection, fill_query_error,
                          fill_query_response)
from .density import DensityConfig, QueryError, SearchBox, WEIGHTINGS
from .live import LiveDensity
from .store import Bounds, Integrity, open_store, StoreRefused, validate

DEFAULT_STORE = os.path.join('~', '.ros', 'pegflex', 'experiences.sqlite')
#: get_density_info's recent_query_ms holds the server's own time of this many last queries
RECENT_QUERIES = 1000


def _validate_parameters(parameters) -> SetParametersResult:
    """Check what the descriptors' ranges cannot: the weighting, the cp search box."""
    values = {p.name: p.value for p in parameters}
    if values.get('weighting', WEIGHTINGS[0]) not in WEIGHTINGS:
        return SetParametersResult(successful=False, reason=(
            f'weighting {values["weighting"]!r} is not one of {", ".join(WEIGHTINGS)}'))
    lower, upper = values.get('cp_lower'), values.get('cp_upper')
    if lower is not None and upper is not None:
        try:
            SearchBox(tuple(lower), tuple(upper))
        except ValueError as err:
            return SetParametersResult(successful=False, reason=(
                f'cp_lower {list(lower)} / cp_upper {list(upper)}: {err}'))
    return SetParametersResult(successful=True)


class DensityServer(Node):
    """Serve the compound KDE of the experience store; inserts are durable before answered."""

    def __init__(self, **kwargs) -> None:
        super().__init__('density_server', **kwargs)
        ro = {'read_only': True}
        self.declare_parameter('store_path', DEFAULT_STORE, ParameterDescriptor(
            description='SQLite experience store; created (WARN) when missing in a directory '
                        'that exists, refused when unreadable, unwritable or corrupt', **ro))
        self.declare_parameter('create_store', False, ParameterDescriptor(
            description='start a new empty store when store_path does not exist (a given path '
                        'that is not there is refused otherwise, as a typo would be; the '
                        'default store_path is created on a first run)', **ro))
        self.declare_parameter('accept_loss', False, ParameterDescriptor(
            description='serve a store whose rows differ from its count of acknowledged '
                        'experiences (reported at ERROR; refused otherwise)', **ro))
        self.declare_parameter('sigma_p', 0.05, ParameterDescriptor(
            description='cp bandwidth [-] in box units (cp axes standardised by the box)',
            floating_point_range=[FloatingPointRange(from_value=1e-4, to_value=1.0)], **ro))
        self.declare_parameter('sigma_o', 0.05, ParameterDescriptor(
            description='feature bandwidth [-]',
            floating_point_range=[FloatingPointRange(from_value=1e-6, to_value=1e3)], **ro))
        self.declare_parameter('weighting', 'clearance', ParameterDescriptor(
            description='particle weights: clearance (eq. 14) | equal', **ro))
        self.declare_parameter('cp_lower', [-0.5, -0.5, -0.5], ParameterDescriptor(
            description='cp search box lower bounds (x, z, pitch), normalised', **ro))
        self.declare_parameter('cp_upper', [1.5, 1.5, 1.5], ParameterDescriptor(
            description='cp search box upper bounds (x, z, pitch), normalised', **ro))
        self.declare_parameter('max_clearance', Bounds.max_clearance, ParameterDescriptor(
            description='[m] largest min_clearance add_experience accepts',
            floating_point_range=[FloatingPointRange(from_value=1e-4, to_value=1.0)], **ro))
        self.declare_parameter('max_feature', Bounds.max_feature, ParameterDescriptor(
            description='[-] largest feature value add_experience accepts (features are '
                        'deflection norms over the free length, about <= 2 for real objects)',
            floating_point_range=[FloatingPointRange(from_value=1e-3, to_value=1e3)], **ro))
        self.declare_parameter('sparse', False, ParameterDescriptor(
            description='compress the particles into fewer, wider kernels', **ro))
        self.declare_parameter('sparse_target', 2000, ParameterDescriptor(
            description='kernels of the sparse density',
            integer_range=[IntegerRange(from_value=1, to_value=10_000_000)], **ro))
        p = {n: self.get_parameter(n).value for n in (
            'store_path', 'create_store', 'accept_loss',
            'sigma_p', 'sigma_o', 'weighting', 'cp_lower',
            'cp_upper', 'max_clearance', 'max_feature', 'sparse', 'sparse_target')}
        validate_start_parameters(self, _validate_parameters)  # all read-only: once, here
        config = DensityConfig(p['sigma_p'], p['sigma_o'], p['weighting'],
                               SearchBox(tuple(p['cp_lower']), tuple(p['cp_upper'])))
        bounds = Bounds(config.box.lower, config.box.upper, p['max_clearance'],
                        p['max_feature'])
        # the default's directory (~/.ros/pegflex) is made on a first run; a given one must exist
        default = p['store_path'] == DEFAULT_STORE
        wanted = os.path.abspath(os.path.expanduser(p['store_path']))
        if not (default or p['create_store'] or os.path.exists(wanted)):
            raise StoreRefused(f'{wanted}: no such store; expected an existing experience '
                               'store (or -p create_store:=true to start a new empty one)')
        self._store, found = open_store(p['store_path'], bounds, p['accept_loss'],
                                        create_directory=p['store_path'] == DEFAULT_STORE)
        self._store_path = self._store.path
        self._log_store(found)
        self._live = LiveDensity(self._store, config, p['sparse_target'] if p['sparse'] else 0)
        self._config = config
        self.get_logger().info(
            f'density of {self._live.particles} particles; sigma_p {config.sigma_p}, sigma_o '
            f'{config.sigma_o}, weighting {config.weighting}, box {config.box.lower}..'
            f'{config.box.upper}, sparse {p["sparse"]} (target {p["sparse_target"]})')
        # the server's own time per query [ms], newest last, and the count (queries answered
        # in the pool and inline may end together)
        self._query_ms: collections.deque = collections.deque(maxlen=RECENT_QUERIES)
        self._queries = 0
        self._timing = threading.Lock()
        queries = ReentrantCallbackGroup()
        # reentrant: concurrent inserts wait in LiveDensity.record for one group commit
        self._insert_group = ReentrantCallbackGroup()
        self._srv_query = self.create_service(
            GetControlPoint, '/pegflex/get_control_point', self._on_query,
            qos_profile=SERVICE_QOS, callback_group=queries)
        self._srv_add = self.create_service(
            AddExperience, '/pegflex/add_experience', self._on_add, qos_profile=SERVICE_QOS,
            callback_group=self._insert_group)
        self._srv_info = self.create_service(
            GetDensityInfo, '/pegflex/get_density_info', self._on_info, qos_profile=SERVICE_QOS,
            callback_group=queries)
        # the groups' modes are searched after ready, so a large store answers sooner (about
        # half of a 1M-particle start), and so is a sparse density's first compression (about
        # 1.5 s at 1M); a query meanwhile is answered as exactly, from the raw particles until
        # the compressed density is in (as between later recompressions), the first of a
        # group searching that group itself
        self._warm = threading.Thread(target=self._warm_up, name='density_warm', daemon=True)
        self._timer = self.create_timer(0.5, self._on_timer,
                                        callback_group=MutuallyExclusiveCallbackGroup())
        self.get_logger().info('density_server ready')
        self._warm.start()

    def _warm_up(self) -> None:
        started = time.perf_counter()
        sparse = ''
        if self._live.sparse_target > 0 and self._live.particles:
            self._live.recompress()
            sparse = (f' (first compressed to the sparse density of '
                      f'{len(self._live.snapshot().kernels)} kernels, in '
                      f'{(time.perf_counter() - started) * 1e3:.0f} ms)')
        warmed = self._live.snapshot().warm() if self._live.particles else 0
        try:
            self.get_logger().info(
                f'warmed: modes of {warmed} feature group(s) searched in '
                f'{(time.perf_counter() - started) * 1e3:.0f} ms, after ready{sparse}')
        except Exception:  # noqa: B902 - the node was destroyed meanwhile (a quick stop)
            pass

    def _log_store(self, found: Integrity) -> None:
        log = self.get_logger()
        path = self._store_path
        if found.counter != found.rows:
            log.error(f'store {path}: {found.counter} experiences were acknowledged, '
                      f'{found.rows} are stored; accept_loss is true: serving the {found.rows} '
                      'rows, the counter is reset to them')
        if self._store.counter_initialised:
            log.warning(f'store {path} had no count of acknowledged experiences (schema 1): '
                        f'initialised it from the {found.rows} rows it holds')
        if self._store.acks_initialised:
            log.warning(f'store {path} had no {os.path.basename(self._store.acks_path)} (the '
                        'count of acknowledged experiences kept outside the WAL): made it from '
                        f'the {found.rows} rows it holds')
        check = ('integrity ok' if found.counter == found.rows else
                 f'loss accepted (counter {found.counter} reset to {found.rows})')
        text = f'{found.rows} experiences ({found.successes} successful), {check}'
        if self._store.created:
            log.warning(f'store {path}: created new empty store (nothing was there); {text}')
        else:
            log.info(f'store {path}: opened existing store; {text}')

    def _on_query(self, request: GetControlPoint.Request,
                  response: GetControlPoint.Response) -> GetControlPoint.Response:
        started = time.perf_counter()
        try:
            return fill_query_response(response, self._live.snapshot().query(request.features))
        except QueryError as e:
            return fill_query_error(response, e)
        finally:
            took = (time.perf_counter() - started) * 1e3
            with self._timing:
                self._query_ms.append(took)
                self._queries += 1

    def _on_add(self, request: AddExperience.Request,
                response: AddExperience.Response) -> AddExperience.Response:
        response.particles = self._live.particles
        try:
            exp = experience_from_request(request)
            validate(exp, self._store.feature_dimension, self._store.bounds)
        except ValueError as e:
            return fill_add_rejection(response, e, len(request.features),
                                      self._store.feature_dimension)
        try:
            response.particles = self._live.record(exp)
        except ValueError as e:        # found invalid at commit (a concurrent first insert)
            return fill_add_rejection(response, e, len(request.features),
                                      self._store.feature_dimension)
        except Exception as e:  # noqa: B902 - sqlite3 errors of any kind: not committed
            self.get_logger().error(f'store could not commit: {e}')
            response.accepted = False
            response.error_code = AddExperience.Response.STORAGE_ERROR
            response.message = f'the store could not commit: {e}'
            return response
        response.accepted = True
        response.error_code = AddExperience.Response.NONE
        response.message = 'committed'
        return response

    def _on_info(self, request: GetDensityInfo.Request,
                 response: GetDensityInfo.Response) -> GetDensityInfo.Response:
        snap = self._live.snapshot()
        response.success = True
        response.message = 'ok'
        response.experiences = self._live.experiences
        response.particles = snap.particles
        response.kernels = len(snap.kernels)
        response.objects = self._live.objects
        response.feature_dimension = self._live.feature_dimension
        response.sigma_p = self._config.sigma_p
        response.sigma_o = self._config.sigma_o
        response.weighting = self._config.weighting
        response.store_path = self._store_path
        with self._timing:
            response.recent_query_ms = list(self._query_ms)
            response.queries = self._queries
        return response

    def _on_timer(self) -> None:
        if self._warm.is_alive():       # the first compression is the warm-up's
            return
        if self._live.needs_recompress():
            self._live.recompress()

    def close(self) -> None:
        """Close the store (every acknowledged experience is already on disk)."""
        self._store.close()

    @property
    def inline_services(self) -> Collection:
        """Return the services cheap enough to answer in the executor's thread (queries)."""
        return (self._srv_query, self._srv_info)

    def inline_now(self) -> bool:
        """Return whether the queries are cheap now (the density needs no rebuild)."""
        return self._live.current


def main(args: Optional[list] = None) -> int:
    """Run density_server; one FATAL line and exit 1 for a refused store, 2 a bad parameter."""
    init(args)
    executor = None
    node = None
    try:
        node = construct_node(DensityServer)
        executor = CellExecutor(num_threads=4, inline=node.inline_services,
                                inline_if=node.inline_now)
        executor.add_node(node)
        spin_until_stopped(executor)
    except StoreRefused as e:
        rclpy.logging.get_logger('density_server').fatal(f'refused the store {e}')
        return 1
    except StartupRefused as e:
        rclpy.logging.get_logger('density_server').fatal(str(e))
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if executor is not None:
            executor.shutdown()
        bound_teardown()        # a refusal too: its partly built node is destroyed at exit
        if node is not None:
            node.destroy_node()
            node.close()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
