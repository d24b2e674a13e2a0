# SPDX-License-Identifier: Apache-2.0
"""What every pegflex node shares: :mod:`.executor`, :mod:`.qos`, :mod:`.cell_geometry`."""
