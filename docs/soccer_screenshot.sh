#!/usr/bin/env bash
# Screenshot of the SoccerNav viewer in a real Tk window under Xvfb, driven by real mouse
# clicks (xdotool): docs/img/soccer_viewer.png. Needs xvfb, xdotool, imagemagick.
# Run from the repository root: bash docs/soccer_screenshot.sh
set -euo pipefail
out=${1:-docs/img/soccer_viewer.png}
tmp=$(mktemp -d)
cat > "$tmp/driver.py" <<'PY'
import sys

import matplotlib

matplotlib.use("TkAgg")
import numpy as np

from envs.soccer import SoccerViewer

viewer = SoccerViewer(seed=4, interval_ms=40)
viewer.core.reset_envs(np.ones(1, bool), viewer.rng, {"start": (-3.5, -2.0, 0.0), "goal": (-3.5, -2.0)})
viewer.trail = [viewer.core.pos[0].copy()]
viewer.waiting = True
canvas = viewer.figure.canvas
widget = canvas.get_tk_widget()


def report():
    # Screen pixels of the field points the shell script clicks (Tk's y axis points down).
    points = [(3.0, 1.5), (0.0, -0.9), (1.2, 0.4), (2.2, 1.6), (0.0, -0.9), (-3.0, 2.0), (-1.0, 0.0)]
    height = widget.winfo_height()
    for x, y in points:
        px, py = viewer.ax.transData.transform((x, y))
        print(int(widget.winfo_rootx() + px), int(widget.winfo_rooty() + height - py), flush=True)


widget.after(1500, report)
viewer.run()
PY
xvfb-run -a -s "-screen 0 1000x800x24" bash -c "
  python '$tmp/driver.py' > '$tmp/coords' & app=\$!
  sleep 4
  mapfile -t xy < '$tmp/coords'
  click() { xdotool mousemove \${xy[\$1]} click \$2; sleep \${3:-0.3}; }
  click 0 1           # left: target at (3, 1.5)
  click 1 3           # right: obstacles on the way
  click 2 3
  click 3 3
  click 4 2 6         # middle: remove the one at (0, -0.9); the robot drives there
  click 5 1 6         # a new target, then another
  click 6 1 4
  import -window \"\$(xdotool search --name 'SoccerNav viewer' | head -1)\" '$out'
  kill \$app
"
rm -rf "$tmp"
echo "wrote $out"
