# SPDX-License-Identifier: Apache-2.0
"""pegflex_learning: compound KDE over (control point, features) and the experience store."""
