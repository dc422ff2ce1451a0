"""Print the real-time loop's timing on this machine: python bench/rt_check.py [RATE] [S]."""

import json
import sys

from palpsim.assemble import rt_check

if __name__ == "__main__":
    rate = float(sys.argv[1]) if len(sys.argv) > 1 else 1000.0
    duration = float(sys.argv[2]) if len(sys.argv) > 2 else 5.0
    print(json.dumps(rt_check(rate, duration), indent=2, default=str))
