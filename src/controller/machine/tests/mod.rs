//! The sweep controller on a simulated clock: every phase transition and every halt cause as a scripted
//! event sequence. Planning uses one real RGB-D frame of the digital twin (default scenario); marker sets
//! (30 Hz, with ids), robot states (100 Hz, from a kinematic arm that goes where it is told) and B-mode
//! frames (25 Hz) are made up by the script (see [`script`]). Every `Command::Robot` of every test is
//! checked as it leaves the controller: its target inside `SafetyLimits::workspace()`, its force setpoint
//! and speed within the caps. Defaults of `ControllerConfig` and `SafetyLimits` throughout.
//!
//! | test (module)            | transition                                 | triggered by                                                           | expected commands / measured                                                                                 |
//! |--------------------------|--------------------------------------------|------------------------------------------------------------------------|--------------------------------------------------------------------------------------------------------------|
//! | faults                   | (any) -> (same)                            | robot `Late`, repeated; again 2 s later                                | no `StopRobot`; one fault record counting 50 repeats, a second record 2 s later                              |
//! | faults                   | (any) -> (same)                            | source `Malformed` / `Late`                                            | no `StopRobot`; recorded as skipped                                                                          |
//! | faults                   | (any) -> Aborted                           | source `Disconnected`, robot `Refused` / `DeviceStop`, `CommandFailed` | `StopRobot`; the reason names the role                                                                       |
//! | faults                   | (any) -> Aborted                           | `TimeLimit`                                                            | `StopRobot`; the reason names the limit                                                                      |
//! | phases: reference        | Planning -> Approach(Transit)              | camera frame (plans), then 0.8 s of still marker sets (reference)      | nothing on the plan alone; then one free move (no force) 30 mm above the path's start at 40 mm/s, 0.8-1.1 s  |
//! | phases: retries          | Planning -> Planning; Planning -> Aborted  | a frame without the line, `planning_attempts` - 1 times / that many    | nothing, a later good frame plans; then `StopRobot`, "planning failed 5 times"                               |
//! | phases: approach         | Transit -> Descend -> Sweep                | probe within 1.5 mm of the point above; in-band force held 0.3 s       | free moves above the start; force commands (5 N) onto it at 8 mm/s; sweep 0.30-0.31 s after touch-down       |
//! | phases: settle restarts  | Descend -> Sweep                           | force 2.5 N off the setpoint for one state while settling              | the settle time counts again from the return to the band                                                     |
//! | phases: end              | Sweep -> Finishing -> Done                 | measured progress within 0.5 mm of the path's end; retract reached     | force commands at 10 mm/s (9-10.5 mm/s measured); free moves 30 mm up the probe axis, 0.7-0.85 s; no `StopRobot`; every frame recorded at Done |
//! | halts: motion            | Sweep -> Halted(Motion)                    | end markers shifted 15 mm at 15 mm/s                                   | `StopRobot` 0.33-0.45 s after the motion began; onset <= 0.2 s late; breakpoint = progress at onset; no motion command while halted, arm still |
//! | halts: resume            | Halted(Motion) -> Approach(Lift) -> .. -> Sweep | the object still after a 12 mm shift and 3 deg turn               | `SetSegmentCorrection` (segment 1, <= 0.5 mm off the truth) 1.3-1.6 s after the motion ended; path moved <= 0.5 mm off; free lift 30 mm, then transit, descent, sweep in segment 1 from breakpoint - 3 mm |
//! | halts: markers hidden    | Sweep -> `Halted(MarkersLost)` -> Approach(Lift) | 3 of 5 markers hidden 0.5 s; back and still for 1.5 s              | `StopRobot` 0.50-0.54 s after the last sighting; `SetSegmentCorrection` (segment 1, no motion) 1.3-1.45 s after the return |
//! | halts: camera silent     | Sweep -> `Halted(MarkersLost)`               | no marker set for longer than `camera_timeout_s`, markers unseen 0.5 s | `StopRobot` 0.50-0.51 s after the last set                                                                   |
//! | halts: blind             | `Halted(MarkersLost)` -> Aborted             | 3 of 5 markers hidden for `blind_abort_s` (60 s)                       | `StopRobot`, "too few markers in view for 60 s", 60.00-60.01 s after the last sighting; no motion before     |
//! | halts: stale, fresh      | Sweep -> `Halted(StaleRobot)` -> Approach(Lift) -> .. -> Sweep | no robot state for `max_state_age_s` (0.1 s); a fresh state | `StopRobot` on a 0.10-0.11 s old state; nothing while stale; one free lift 30 mm up from the probe; sweep again, segment 0 |
//! | halts: stale, abort      | `Halted(StaleRobot)` -> Aborted              | no robot state for 0.1 s + `robot_stale_abort_s` (2 s)                 | `StopRobot`, "no robot state for 2.0 s", 2.10-2.12 s after the last state                                    |
//! | halts: rejected          | Halted(Motion) -> Aborted                  | two markers slip 12 mm apart during a motion (not rigid)               | `StopRobot`, "re-registration rejected: ..."; decision `Abort`; no `SetSegmentCorrection`                    |
//! | halts: not still         | Halted(Motion) -> Aborted                  | 20 mm back and forth every second for 40 s                             | `StopRobot`, "the object did not come to rest", 30.00-30.05 s after the halt; one halt; no motion command    |
//! | safety: force            | Sweep -> Aborted                           | a state with 16 N (cap 15 N)                                           | `StopRobot` on that state, "safety: force 16.0 N over the 15.0 N cap"; no command after                      |
//! | safety: workspace state  | Sweep -> Aborted                           | a state 10 mm outside the box's +y face                                | `StopRobot` on that state, "safety: probe at (..) mm is outside the workspace box"; no command after         |
//! | safety: workspace target | Planning -> Aborted                        | the reference set, the approach target 30 mm above a box top 10 mm over the path | no `Robot` command at all; `StopRobot`, "safety: target (..) mm is outside the workspace box"      |
//! | safety: force sign       | Descend -> Aborted                         | the arm reports the reaction (-5 N) after touch-down                   | `StopRobot` on the 3rd reversed reading, the reason says "set `force_sign = -1`" and the -5.0 N; no sweep    |
//! | frames: holdback         | (Approach, Sweep)                          | B-mode frames at 25 Hz                                                 | every frame `Record`ed; before the sweep not compounded (`NotSweeping`); in the sweep `Compound`ed 1.00-1.01 s after acquisition, placed with the pose at its time (< 1e-6) |
//! | frames: motion           | Sweep -> Halted(Motion)                    | a motion during the sweep                                              | frames from the onset to the detection `Record`ed, not compounded (`ObjectMoving`); those before compounded   |
//! | frames: contact lost     | Sweep -> Sweep (no transition)             | measured force 0 N for 0.5 s                                           | no halt or abort: force commands (5 N) go on; its 12-13 frames `Record`ed, not compounded (`NoContact`); compounding resumes with contact |

mod faults;
mod frames;
mod halts;
mod phases;
mod safety;
mod script;
