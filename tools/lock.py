# SPDX-License-Identifier: Apache-2.0
"""
Write requirements.txt, the full pinned lock, from a pip resolution report of requirements.in.

Usage: pip install --dry-run --ignore-installed --report REPORT -r requirements.in
       python tools/lock.py REPORT > requirements.txt
A report lists what pip resolved from the index; ``pip freeze`` would also list the inner
egg-infos that the ROS wheels vendor, which are not installable on their own.
"""

import json
import sys

HEADER = """\
# Pinned PyPI wheels of the embedded workspace (.venv), Python 3.11: the full lock of
# requirements.in, written by `make lock` (tools/lock.py). Do not edit by hand.
"""


def main() -> int:
    with open(sys.argv[1]) as f:
        report = json.load(f)
    pins = sorted((i['metadata']['name'].lower(), i['metadata']['version'])
                  for i in report['install'])
    sys.stdout.write(HEADER + ''.join(f'{name}=={version}\n' for name, version in pins))
    return 0


if __name__ == '__main__':
    sys.exit(main())
