"""Peak resident memory of a command: `python tools/peak_rss.py -- CMD ARGS...` prints JSON.

The figure is the largest RSS of any one process the command waited for (getrusage's
ru_maxrss of the children), which for `app.py` is the show's own process.
"""

from __future__ import annotations

import json
import resource
import subprocess
import sys
import time


def main(argv: list[str]) -> int:
    if argv[:1] == ["--"]:
        argv = argv[1:]
    if not argv:
        print("usage: python tools/peak_rss.py -- CMD [ARGS...]", file=sys.stderr)
        return 2
    began = time.monotonic()
    done = subprocess.run(argv, stdout=subprocess.DEVNULL)
    peak_kib = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    print(json.dumps({"command": argv, "exit": done.returncode, "peak_rss_mb": round(peak_kib / 1024, 1),
                      "wall_s": round(time.monotonic() - began, 1)}))
    return done.returncode


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
