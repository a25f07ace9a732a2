"""The 3D simulation view (seed section 4, Fig. 7): the machine over the present terrain, the
design surface, and the planned and executed bucket-tip trajectories.

Two outputs from one recorded run (a trace: `sim.trace.TraceRecorder`, or the version-1
trace of `sim.lockstep.run_dig`; saved as `trace.json` in a run directory), both written by
`render_run` (and by `write_replay` and `write_run`, which save the trace first):

- snapshot.png (`sim.view.snapshot`): drawn with matplotlib's mplot3d (Agg);
- replay.html (`sim.view.replay`): one self-contained HTML file that works offline: the run
  inline as JSON, a canvas drawn by the page's JavaScript (package data in
  `sim/view/assets/`; painter's algorithm, Lambert shading), a time slider, play/pause and
  speed, drag to turn, shift-drag to pan, wheel to zoom.

The modules: `files` reads the run directory's inputs, checked (`ViewError` when a run
cannot be drawn; the outputs are written whole, `daemon.shared.files`); `machine` is the machine's solid model posed by
its joints; `scene` is the run in display coordinates and the faces of its terrain, truck
and load; `snapshot` and `replay` draw it; `run_dir` does it for a run directory.

What is drawn, in both:

- the machine as shaded solids: two tracks and the car body (fixed on the site), the upper
  structure turning with the swing (revolving frame, cab, counterweight, boom bracket), the
  boom and arm, the hydraulic cylinders and the bucket linkage (from `sim.linkage`'s pins, so
  that the cylinders are the lengths the plant computes), and the bucket from the kinematics'
  bucket outline (`daemon.shared.geometry.kinematics.BUCKET_PROFILE`); soil shows in its mouth when
  it holds some;
- the present terrain as a shaded surface, coloured by height, tinted by cut depth (and
  fill) against the terrain at the start;
- the design surface, semi-transparent: the run directory's `design.json`
  (``{"v": 1, "triangles": [[[X, Y, H], [X, Y, H], [X, Y, H]], ...]}``, site frame) when
  there is one, else the trace's own design rectangle (lockstep runs);
- the planned tip trajectory: the pass active at the time from the run directory's
  `planned.json` (``{"v": 1, "passes": [{"t_s": ..., "kind": ..., "points": [[X, Y, H],
  ...]}]}``; ``"clock": "monotonic"`` says its times are the host's monotonic clock, else they
  count from the simulator's start), else the trace's per-sample planned tip;
- the executed tip trajectory (the last `sim.view.scene.TRAIL_S` seconds up to the time);
- the truck with its bed and the load in it, when the run has one.

Display axes: east (site Y) to the right, north (site X) away, height up, in metres from the
machine's swing centre on the ground (the origin, printed with the figure). Long runs are
decimated for the HTML (`sim.view.replay.MAX_HTML_SAMPLES`, `MAX_HTML_TERRAIN_FRAMES`), so that
a 10-minute run stays a few MB.
"""

from sim.view.files import ViewError, load_trace
from sim.view.run_dir import render_run, write_replay, write_run

__all__ = ["ViewError", "load_trace", "render_run", "write_replay", "write_run"]
