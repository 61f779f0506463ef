"""Test-wide setup: pymavlink must speak MAVLink 2 before anything imports it."""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"
