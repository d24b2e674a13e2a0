# SPDX-License-Identifier: Apache-2.0
"""
density_tool: inspect, exchange and plot an experience store; query a running density_server.

Subcommands::

    density_tool info   --store PATH                     experiences, particles, objects, d
                        [--features-of OBJECT]           ... or one object's features (f0)
    density_tool import --store PATH FILE.npz|FILE.csv   add a dataset (one transaction; a
                        [--cp-lower ..] [--cp-upper ..]  row outside the bounds refuses it all)
                        [--max-clearance M] [--max-feature F]
    density_tool export --store PATH FILE.npz|FILE.csv   write the store (format: store.py)
    density_tool plot   --store PATH --features F,.. --out fig.png   Fig. 7 cloud + density slice
    density_tool sparse --store PATH --features F,.. [--targets 5000,1000,...]  compression study
    density_tool query  --features F,...                 call /pegflex/get_control_point (DDS)
    density_tool add    --object-id ID --features F,.. --cp X,Z,P --success 1 --clearance C
                                                         call /pegflex/add_experience (DDS)
    density_tool status                                  call /pegflex/get_density_info (DDS)

The offline subcommands read the SQLite file directly (WAL allows it while a server runs).
``add`` is checked by the server against its own bounds (error_code OUT_OF_BOUNDS = 4).
"""

import argparse
import os
import signal
import sys
import time
from typing import List, Optional

import numpy as np

from .density import CompoundKDE, DensityConfig, QueryError, SearchBox
from .store import Bounds, ExperienceStore, StoreRefused


def _floats(text: str) -> List[float]:
    try:
        return [float(v) for v in text.replace(' ', '').split(',') if v]
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected comma-separated numbers, got {text!r}')


def _store(path: str, bounds: Optional[Bounds] = None,
           create: bool = False) -> ExperienceStore:
    """
    Open the store, saying once on stderr when its ``.acks`` file was made.

    Only ``import`` (``create``) starts a new store at a path that is not there; the commands
    that read one refuse it, as density_server does a typo, instead of leaving an empty store.
    """
    if not create and not os.path.exists(path):
        raise StoreRefused(f'{os.path.abspath(path)}: no such store; expected an existing '
                           'experience store (density_tool import makes one from a dataset)')
    store = ExperienceStore(path, bounds)
    if store.acks_initialised:
        print(f'store {store.path} had no {store.acks_path} (the count of acknowledged '
              f'experiences kept outside the WAL): made it from the {store.count()} rows it '
              'holds', file=sys.stderr)
    return store


def _config(args: argparse.Namespace) -> DensityConfig:
    return DensityConfig(args.sigma_p, args.sigma_o, args.weighting,
                         SearchBox(tuple(args.cp_lower), tuple(args.cp_upper)))


def _density(args: argparse.Namespace) -> CompoundKDE:
    with _store(args.store) as store:
        arr = store.arrays(success_only=True)
    return CompoundKDE.from_particles(arr.object_id, arr.features, arr.cp, arr.min_clearance,
                                      _config(args))


def cmd_info(args: argparse.Namespace) -> int:
    """Print what the store holds (or, with ``--features-of``, one object's features)."""
    with _store(args.store) as store:
        arr = store.arrays()
        meta = store.metadata()
    if args.features_of is not None:
        sel = arr.object_id == args.features_of
        if not sel.any():
            raise ValueError(f'no object {args.features_of!r} in {args.store}; it holds '
                             f'{", ".join(sorted(set(arr.object_id.tolist()))) or "nothing"}')
        # the mean over its rows (one vector for a sweep's object; per-scan features vary a
        # little), comma-separated as query and plot take them
        print(','.join(f'{v:.9g}' for v in arr.features[sel].mean(axis=0)))
        return 0
    print(f'store {args.store}')
    print(f'experiences {len(arr)}  successes (particles) {int(arr.success.sum())}  '
          f'failures {int((~arr.success).sum())}')
    print(f'feature_dimension {meta.get("feature_dimension", 0)}  schema_version '
          f'{meta.get("schema_version")}')
    for obj in np.unique(arr.object_id):
        sel = arr.object_id == obj
        ok = sel & arr.success
        mean_c = arr.min_clearance[ok].mean() * 1e3 if ok.any() else 0.0
        print(f'  {obj}: {int(sel.sum())} attempts, {int(ok.sum())} successes, mean clearance '
              f'{mean_c:.2f} mm, sources {sorted(set(arr.source[sel].tolist()))}')
    return 0


def cmd_import(args: argparse.Namespace) -> int:
    """Add a dataset to the store."""
    bounds = Bounds(tuple(args.cp_lower), tuple(args.cp_upper), args.max_clearance,
                    args.max_feature)
    with _store(args.store, bounds, create=True) as store:
        n = store.import_(args.file)
        print(f'imported {n} experiences from {args.file}; the store holds {store.count()}')
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    """Write the store to a dataset file."""
    with _store(args.store) as store:
        n = store.export(args.file)
    print(f'exported {n} experiences to {args.file}')
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    """Write the Fig. 7 style point cloud and a density slice at cp* to a PNG."""
    from .plotting import plot_store
    with _store(args.store) as store:
        arr = store.arrays(success_only=True)
    kde = CompoundKDE.from_particles(arr.object_id, arr.features, arr.cp, arr.min_clearance,
                                     _config(args))
    result = plot_store(args.out, arr, kde, args.features)
    print(f'wrote {args.out}: cp* = {np.round(result.cp, 4).tolist()}, density '
          f'{result.density:.6g}')
    return 0


def cmd_sparse(args: argparse.Namespace) -> int:
    """Print argmax shift and L2 density difference against compression ratio."""
    from .sparse import study
    kde = _density(args)
    print(f'{kde.particles} particles; f0 = {args.features}')
    print('| target | kernels | ratio | argmax shift [box] | L2 diff (rel) | compress [s] | '
          'query [ms] |')
    print('|---|---|---|---|---|---|---|')
    for r in study(kde, args.features, [int(t) for t in args.targets]):
        print(f'| {r["target"]} | {r["kernels"]} | {r["ratio"]:.1f} | {r["argmax_shift"]:.2e} | '
              f'{r["l2_difference"]:.2e} | {r["compress_s"]:.3f} | {r["query_ms"]:.2f} |')
    return 0


#: [s] an unanswered request that may go twice is sent again this often (_call)
RESEND_AFTER = 1.0


def _call(srv_type, name: str, request, timeout: float, probe=None):
    """
    Return the answer to ``request`` on service ``name``, or None (said on stderr) in ``timeout``.

    A new client's first reply can be dropped: right after ``wait_for_service`` the server
    may not have matched this process's response reader, and rmw_fastrtps drops the reply
    after 100 ms (``failed to send response (timeout)`` in the server's log). So a request
    that may go twice (``probe`` None: a query) is sent again every :data:`RESEND_AFTER` s
    while unanswered; for one that must go once, ``probe`` (a request the server refuses,
    changing nothing) is sent that way first, and the request once it has been answered.
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions
    from pegflex_common.executor import bound_teardown
    from pegflex_common.qos import SERVICE_QOS
    from pegflex_common.resend import first_answer, spun
    # Ctrl-C stays Python's KeyboardInterrupt (main says "interrupted"): rclpy's handler would
    # shut the context down under the waiting call, which then raised RCLError (a traceback)
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(f'density_tool_{int(time.time() * 1e3) % 100000}')
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    deadline = time.monotonic() + timeout

    def send(req, again: bool):
        return first_answer(lambda: client.call_async(req), spun(executor),
                            max(deadline - time.monotonic(), 0.0),
                            RESEND_AFTER if again else None)
    try:
        client = node.create_client(srv_type, name, qos_profile=SERVICE_QOS)
        if not client.wait_for_service(timeout_sec=timeout):
            print(f'service {name} not available after {timeout} s', file=sys.stderr)
            return None
        if probe is not None and send(probe, True) is None:
            print(f'no answer from {name} within {timeout} s', file=sys.stderr)
            return None
        result = send(request, probe is None)
        if result is None:
            print(f'no answer from {name} within {timeout} s', file=sys.stderr)
        return result
    finally:
        bound_teardown()        # a DDS teardown that hangs: every stack printed, exit 1
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()


def _code(response) -> str:
    """Return a response's error_code with its constant's name (``4 (OUT_OF_BOUNDS)``)."""
    cls = type(response)
    names = [k for k in dir(cls) if k.isupper() and type(getattr(cls, k)) is int
             and getattr(cls, k) == response.error_code]
    return f'{response.error_code} ({names[0]})' if names else str(response.error_code)


def cmd_query(args: argparse.Namespace) -> int:
    """Call /pegflex/get_control_point and print the response."""
    from pegflex_msgs.srv import GetControlPoint
    res = _call(GetControlPoint, '/pegflex/get_control_point',
                GetControlPoint.Request(features=args.features), args.timeout)
    if res is None:
        return 2
    print(f'success: {res.success}\nerror_code: {_code(res)}\nmessage: {res.message}\n'
          f'control_point: x={res.control_point.x:.6f} z={res.control_point.z:.6f} '
          f'pitch={res.control_point.pitch:.6f}\ndensity: {res.density:.6g}\n'
          f'expected_clearance: {res.expected_clearance:.6g}\nparticles: {res.particles}')
    return 0 if res.success else 1


def cmd_add(args: argparse.Namespace) -> int:
    """Call /pegflex/add_experience and print the response."""
    from pegflex_msgs.msg import ControlPoint
    from pegflex_msgs.srv import AddExperience
    if len(args.cp) != 3:
        print('--cp needs 3 values x,z,pitch', file=sys.stderr)
        return 2
    if args.success and args.clearance is None:
        print('a success needs --clearance (its minimal clearance, m)', file=sys.stderr)
        return 2
    req = AddExperience.Request(object_id=args.object_id, features=args.features,
                                control_point=ControlPoint(x=args.cp[0], z=args.cp[1],
                                                           pitch=args.cp[2]),
                                success=bool(args.success), min_clearance=args.clearance or 0.0,
                                source=args.source)
    # an add without features is refused (nothing stored): the probe before the add, which
    # goes once (a second copy would store the experience twice)
    res = _call(AddExperience, '/pegflex/add_experience', req, args.timeout,
                probe=AddExperience.Request(object_id='density_tool probe'))
    if res is None:
        return 2
    print(f'accepted: {res.accepted}\nerror_code: {_code(res)}\nmessage: {res.message}\n'
          f'particles: {res.particles}')
    return 0 if res.accepted else 1


def cmd_status(args: argparse.Namespace) -> int:
    """Call /pegflex/get_density_info and print the response."""
    from pegflex_msgs.srv import GetDensityInfo
    res = _call(GetDensityInfo, '/pegflex/get_density_info', GetDensityInfo.Request(),
                args.timeout)
    if res is None:
        return 2
    for name in ('success', 'message', 'experiences', 'particles', 'kernels', 'objects',
                 'feature_dimension', 'sigma_p', 'sigma_o', 'weighting', 'store_path',
                 'queries'):
        print(f'{name}: {getattr(res, name)}')
    recent = list(res.recent_query_ms)
    if recent:
        import numpy as np
        p50, p99 = np.percentile(recent, [50, 99])
        print(f'query_ms: p50 {p50:.2f} p99 {p99:.2f} over the last {len(recent)} queries '
              "(the server's own time, not the transport)")
    return 0


def parser() -> argparse.ArgumentParser:
    """Return the command-line parser."""
    p = argparse.ArgumentParser(prog='density_tool', description=__doc__.split('\n')[1])
    sub = p.add_subparsers(dest='command', required=True)

    def store_cmd(name: str, fn, help_text: str) -> argparse.ArgumentParser:
        s = sub.add_parser(name, help=help_text)
        s.add_argument('--store', required=True, help='SQLite experience store')
        s.set_defaults(fn=fn)
        return s

    def density_args(s: argparse.ArgumentParser) -> None:
        s.add_argument('--features', type=_floats, required=True, help='f0, comma-separated')
        s.add_argument('--sigma-p', type=float, default=0.05)
        s.add_argument('--sigma-o', type=float, default=0.05)
        s.add_argument('--weighting', default='clearance', choices=('clearance', 'equal'))
        s.add_argument('--cp-lower', type=_floats, default=[-0.5, -0.5, -0.5])
        s.add_argument('--cp-upper', type=_floats, default=[1.5, 1.5, 1.5])

    s = store_cmd('info', cmd_info, 'print what the store holds')
    s.add_argument('--features-of', metavar='OBJECT', help="print only this object's feature "
                   'vector (the mean over its rows), comma-separated: a --features value')
    s = store_cmd('import', cmd_import, 'add a .npz/.csv dataset')
    s.add_argument('file')
    s.add_argument('--cp-lower', type=_floats, default=list(Bounds.cp_lower))
    s.add_argument('--cp-upper', type=_floats, default=list(Bounds.cp_upper))
    s.add_argument('--max-clearance', type=float, default=Bounds.max_clearance, help='[m]')
    s.add_argument('--max-feature', type=float, default=Bounds.max_feature)
    store_cmd('export', cmd_export, 'write the store as .npz/.csv').add_argument('file')
    s = store_cmd('plot', cmd_plot, 'PNG: Fig. 7 point cloud and a density slice at cp*')
    density_args(s)
    s.add_argument('--out', required=True, help='PNG file to write')
    s = store_cmd('sparse', cmd_sparse, 'argmax shift and L2 difference vs compression')
    density_args(s)
    s.add_argument('--targets', type=_floats, default=[5000, 2000, 1000, 500, 200, 100, 50])
    for name, fn, help_text in (('query', cmd_query, 'call /pegflex/get_control_point'),
                                ('add', cmd_add, 'call /pegflex/add_experience'),
                                ('status', cmd_status, 'call /pegflex/get_density_info')):
        s = sub.add_parser(name, help=help_text)
        s.add_argument('--timeout', type=float, default=10.0, help='[s] wait bound')
        s.set_defaults(fn=fn)
        if name in ('query', 'add'):
            s.add_argument('--features', type=_floats, required=True,
                           help="the object's feature vector, comma-separated (info "
                                '--features-of OBJECT prints one)')
        if name == 'add':
            s.add_argument('--object-id', required=True)
            s.add_argument('--cp', type=_floats, required=True, help='x,z,pitch (normalised)')
            s.add_argument('--success', type=int, choices=(0, 1), required=True)
            s.add_argument('--clearance', type=float, default=None,
                           help='[m] the minimal clearance of the insertion: required with '
                                '--success 1 (0 gives it no weight under clearance weighting)')
            s.add_argument('--source', default='sim', choices=('sim', 'real'))
    return p


def main(argv: Optional[List[str]] = None) -> int:
    """Run density_tool."""
    args = parser().parse_args(argv)
    # Ctrl-C (SIGINT) ends it with one line even where SIGINT came in ignored (a tool started
    # in the background by a script keeps that setting), as the nodes' init does
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        return args.fn(args)
    except (ValueError, QueryError, OSError, StoreRefused) as e:
        print(f'density_tool {args.command}: {e}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        unsure = (' (an add already sent may have been recorded: density_tool status shows the '
                  "server's count)" if args.command == 'add' else '')
        print(f'density_tool {args.command}: interrupted{unsure}', file=sys.stderr)
        return 130


if __name__ == '__main__':
    sys.exit(main())
