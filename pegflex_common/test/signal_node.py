# SPDX-License-Identifier: Apache-2.0
"""A node run by pegflex_common.executor.run_node, for the signal tests: prints what it sees."""

import sys

from pegflex_common.executor import CellExecutor, run_node
from rclpy.node import Node
from std_msgs.msg import String


class Busy(Node):
    """Ticks a fast timer (argv 'busy': every 0.2 ms, the executor's wait set remade often)."""

    def __init__(self) -> None:
        super().__init__('signal_node')
        self.ticks = 0
        self.pub = self.create_publisher(String, '/signal_node/last', 10)
        if 'busy' in sys.argv:
            self.create_timer(0.0002, self._tick)
        self.get_logger().info('signal_node ready')

    def _tick(self) -> None:
        self.ticks += 1


def _on_stop(node: Busy, executor) -> None:
    # what a node's last act needs: the context up, a publish that goes out
    print(f'on_stop: context ok {node.context.ok()}', flush=True)
    node.pub.publish(String(data='stopped'))
    print('on_stop: published', flush=True)


def main() -> int:
    """Run Busy under a SingleThreadedExecutor, or a CellExecutor with argv 'cell'."""
    factory = (lambda node: CellExecutor(num_threads=2)) if 'cell' in sys.argv else None
    return run_node(Busy, factory, args=[a for a in sys.argv if a not in ('busy', 'cell')],
                    shutdown_timeout=5.0, on_stop=_on_stop)


if __name__ == '__main__':
    sys.exit(main())
