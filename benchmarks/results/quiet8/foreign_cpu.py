"""Every 2 s while a quiet window runs: processes outside this worktree that are not stopped and
used more than 10 % of a CPU over the last 2 s (e.g. jobs started after the window paused the
others), so that a disturbed measurement is seen as such. Run from the worktree's root."""

import os
import time

me, tick, last = os.getcwd(), os.sysconf("SC_CLK_TCK"), {}
while True:
    time.sleep(2.0)
    for p in os.listdir("/proc"):
        if not p.isdigit():
            continue
        try:
            fields = open(f"/proc/{p}/stat").read().rsplit(")", 1)[1].split()
            cwd = os.readlink(f"/proc/{p}/cwd")
        except OSError:
            continue
        if fields[0] == "T" or cwd == me or cwd.startswith(me + "/"):
            continue
        t = (int(fields[11]) + int(fields[12])) / tick
        prev, last[p] = last.get(p, t), t
        if t - prev > 0.2:
            cmd = open(f"/proc/{p}/cmdline").read().replace("\0", " ")[:90]
            print(f"{time.strftime('%H:%M:%S', time.gmtime())} foreign pid {p} "
                  f"{(t - prev) / 2 * 100:.0f}% cwd {cwd} {cmd}", flush=True)
