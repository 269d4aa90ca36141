"""The suite's two tiers (issue 17): what ``make test`` leaves to ``make test-full``, and why.

``make test`` (CI, under 2 minutes on a 2-core machine) runs every in-process test and at least
one real-path test of each feature: rakcd + sim-puma over a kernel pty (or socat), the real
socket, at the default limits. The tests below are marked ``extended`` here, in one list, by
tests/conftest.py: longer runs, repeats of a path at other parameters, and real-time streams whose
behaviour a shorter fast-tier test (named in the reason) already checks. ``make test-full`` runs
them all (about 14 minutes serially); run it before a release and after changing the loop, the
link or the service's process structure.

An entry that no longer names a collected test fails the collection (a renamed test must not drop
out of both tiers' sight unnoticed).
"""

from __future__ import annotations

#: test node id (a test function: all its parameters; a whole file: its path) -> why it is in
#: the full tier only
EXTENDED: dict[str, str] = {
    # ---- CLI
    "tests/test_cli_help.py::test_every_help_example_runs_as_documented":
        "59 s: every help example against a real bench; the parser accepting every example and "
        "each command's help having one stay in test_cli_unit",
    "tests/test_cli_daemon.py::test_upload_start_follow_runs_telemetry_report":
        "16 s: a full Case A plus a report; test_demo runs upload/start/follow on the real path, "
        "test_plots the figures",
    "tests/test_cli_daemon.py::test_demo_json_keep":
        "the --json --keep variant of test_demo (and the only run of the default, whole Case A "
        "demo: make demo runs it; test_demo runs the demo's path with shorter motions)",
    "tests/test_cli_daemon.py::test_lost_servo_fault_reset":
        "test_daemon_motion's servo-killed test covers the fault and reset; "
        "test_followed_run_that_faults_exits_5 the CLI's exit code",
    "tests/test_cli_daemon.py::test_wrong_state_hold_resume_stop":
        "test_daemon_motion::test_hold_and_resume and test_movej_refusals_name_the_problem cover the "
        "states; CLI exit codes in test_cli_unit",
    "tests/test_cli_jobs_watch.py::test_watch_until_done_returns_at_once_when_no_run_is_going":
        "a variant of the 80-column watch test's bench",
    "tests/test_live_cli.py::test_teach_on_a_pty_writes_a_job_that_uploads_and_runs":
        "12 s; rakc jog on a pty stays (test_jog_on_a_pty_moves_joint_1_and_shows_the_live_status)",
    # ---- daemon runs
    "tests/test_daemon.py::test_example2_which_ends_at_speed_completes_through_the_servo":
        "12 s real time; Example 2 is checked offline against the paper in test_core_simulate",
    "tests/test_daemon.py::test_measured_feedback_mode_runs_case_a_within_bounds":
        "measured mode through the daemon stays in test_replay[measured]",
    "tests/test_controller_daemon.py::test_event_triggered_case_a_through_the_daemon_is_the_offline_run[compiled]":
        "the numpy backend's run stays; compiled = numpy per cycle in test_core_fastpath",
    "tests/test_two_process.py::test_a_motion_under_full_client_load_completes_with_every_row_on_disk":
        "13 s at a widened miss limit; the fuzz (test_socket_fuzz) loads the socket at the defaults "
        "and asserts the loop's lateness",
    "tests/test_live_daemon.py::test_live_stream_from_the_python_client_then_the_timeout_halts_smoothly":
        "35 s stream; test_live_joint_jog_and_pose_target stays, the bound and the timeout's "
        "deceleration are unit-tested on a fake clock in test_live_core",
    "tests/test_liveview.py": "32 s: the live-view extra's WebSocket stream (foxglove-sdk)",
    "tests/test_reliability_soak.py": "23 s; bench/soak.py is the soak",
    "tests/test_systemd_notify.py::test_ready_status_watchdog_and_clean_stop":
        "11 s (two watchdog intervals); test_daemon_motion's notify test (READY, STATUS, WATCHDOG) stays",
    # ---- the link's faults: one of each kind stays
    "tests/test_reliability_line.py::test_a_50ms_stall_of_the_servo_itself_rides_through":
        "gaps under the miss limit on the fake clock (test_supervisor); the servo's backlog after a "
        "gap in test_sim_puma_safety's 0.5 s gap tests",
    "tests/test_reliability_line.py::test_corruption_rides_through_and_corrupt_frames_are_never_acted_on[0.0001]":
        "the 1e-3 rate stays",
    "tests/test_reliability_line.py::test_corruption_rides_through_and_corrupt_frames_are_never_acted_on[0.003]":
        "the 1e-3 rate stays",
    "tests/test_reliability_line.py::test_corruption_injected_by_sim_puma_itself_is_never_acted_on":
        "corruption on the line stays (the 1e-3 run)",
    "tests/test_reliability_line.py::test_servo_side_port_closed_and_reopened_faults_then_recovers":
        "the controller side's close and reopen stays",
    "tests/test_hil_socat.py::test_full_uploaded_run_then_link_loss_and_recovery":
        "11 s; the unit files' socat bench stays, link loss stays in test_reliability_line",
    "tests/test_hil_socat.py::test_servo_on_another_host_through_socket_url":
        "the socket:// URL link; the socat bench from the unit files stays",
    "tests/test_reliability_process.py::test_rakcd_sigterm_mid_run_then_restart":
        "SIGKILL mid-run stays; SIGTERM mid-run stays in test_daemon_motion",
    "tests/test_sim_puma_safety.py::test_gap_backlog_acts_only_on_the_newest_setpoint[2.0]":
        "the 0.5 s gap stays",
    "tests/test_sim_puma_safety.py::test_gap_beyond_the_miss_limit_is_a_timeout_and_moves_nothing[2.0]":
        "the 0.5 s gap stays",
    "tests/test_sim_puma_safety.py::test_gap_with_hold_in_the_backlog_moves_nothing[2.0]":
        "the 0.5 s gap stays",
    # ---- second round: variants and paths another fast-tier test takes
    "tests/test_daemon_motion.py::test_a_client_that_never_reads_blocks_nothing":
        "test_reliability_input's never-reading clients stay",
    "tests/test_daemon.py::test_idle_clients_are_disconnected_and_open_modes_refused":
        "the idle timeout stays in test_socket_slots, the open socket mode's refusal in "
        "test_daemon_unit::test_bad_config_names_the_setting",
    "tests/test_daemon.py::test_testbed_client_survives_an_idle_disconnect": "the test bench's own client",
    "tests/test_daemon_motion.py::test_realtime_measures_are_options_and_logged":
        "the options' parsing stays in test_daemon_unit; test_daemon's runs use the defaults",
    "tests/test_daemon.py::test_velocity_feed_forward_stream_is_accepted_by_the_servo":
        "the feed-forward frames are in the protocol's vectors and test_sim_puma",
    "tests/test_live_daemon.py::test_live_jog_stops_at_the_joint_bound_then_hold_resume_stop":
        "the bound is unit-tested in test_live_core; the live jog and pose target through the daemon stay",
    "tests/test_replay.py::test_a_daemon_run_replays_bit_for_bit_and_a_doctored_record_is_caught[commanded]":
        "the measured-feedback run's replay stays (it also covers measured mode through the daemon)",
    "tests/test_state_dir.py::test_checker_tracker_and_loop_die_with_a_killed_service[replaced]":
        "the first checker's case stays",
    # ---- third round: the input matrix in process, and more repeats
    "tests/test_reliability_input.py::test_bad_job_upload_gets_a_clear_error":
        "every case in process: test_service_inprocess::test_every_bad_job_of_the_input_matrix",
    "tests/test_reliability_input.py::test_bad_csv_upload_gets_a_clear_error":
        "every case in process: test_service_inprocess::test_every_bad_csv_of_the_input_matrix",
    "tests/test_reliability_input.py::test_malformed_request_gets_a_clear_error_and_the_connection_stays_usable":
        "every case in process (test_every_bad_request_of_the_input_matrix; resume/reset when idle "
        "in test_supervisor); the daemon's oversized, pipelined and deaf-client tests stay",
    "tests/test_daemon_urdf.py::test_a_7_joint_urdf_arm_runs_a_job_through_the_daemon_and_the_emulator":
        "14 s; a 6-joint URDF arm's run through the daemon stays, URDF chains against Pinocchio in "
        "test_core_urdf, a 7-joint servo session in test_sim_puma_arms",
    "tests/test_mcap.py::test_without_mcap_a_daemon_records_csv_and_says_once_why":
        "the same without the daemon: test_without_the_mcap_package_runs_are_csv_only_and_the_log_says_so_once",
    "tests/test_reliability_line.py::test_dropped_frames_ride_through_and_the_gaps_are_exactly_the_drops":
        "missed FEEDBACKs within the miss limit on the fake clock (test_supervisor); corruption on "
        "the line stays",
    "tests/test_reliability_line.py::test_a_50ms_stall_rides_through_with_the_counters_showing_it":
        "gaps under the miss limit on the fake clock (test_supervisor); the servo's backlog after a "
        "gap in test_sim_puma_safety's 0.5 s gap tests; the 1 s stall's fault on the line stays",
    "tests/test_core_simulate.py::test_perturbed_plant_differs_and_stays_bounded[ex2_spiral_circle.yaml]":
        "Case A's perturbed plant stays",
    "tests/test_core_fastpath.py::test_fast_path_equals_reference_over_whole_runs[ex2_spiral_circle.yaml]":
        "Case A and B (both T_J) stay",
}


def extended_reason(nodeid: str) -> str | None:
    """The reason ``nodeid`` is in the full tier only, or None (it is in both)."""
    return (EXTENDED.get(nodeid) or EXTENDED.get(nodeid.split("[", 1)[0])
            or EXTENDED.get(nodeid.split("::", 1)[0]))


def unmatched(nodeids: list[str]) -> list[str]:
    """Entries of EXTENDED whose file was collected but which name no collected test."""
    files = {n.split("::", 1)[0] for n in nodeids}
    ids = set(nodeids) | {n.split("[", 1)[0] for n in nodeids}
    return [key for key in EXTENDED if key.split("::", 1)[0] in files
            and "::" in key and key not in ids]


#: the fast tier's longest files, longest first (seconds, measured with -n 2 at load 3-4 on
#: 2026-12-18). ``make test`` hands whole files to its two workers one at a time in collection
#: order (``--dist loadfile --no-loadscope-reorder``), so starting with the long ones keeps a worker
#: from being left with one long file at the end (longest-processing-time-first). Only the order
#: depends on this list; a file missing from it runs after these.
SLOW_FIRST: tuple[str, ...] = (
    "tests/test_daemon_motion.py",          # 31.6
    "tests/test_reliability_line.py",       # 28.8
    "tests/test_cli_daemon.py",             # 23.8
    "tests/test_core_simulate.py",          # 20
    "tests/test_input_surface.py",          # 17.7
    "tests/test_state_dir.py",              # 16.1
    "tests/test_reliability_process.py",    # 16.1
    "tests/test_socket_fuzz.py",            # 16.0
    "tests/test_core_fastpath.py",          # 14.2
    "tests/test_daemon.py",                 # 13.7
    "tests/test_protocol_properties.py",    # 13.0
    "tests/test_cli_jobs_watch.py",         # 13.1
    "tests/test_plots.py",                  # 11.5
    "tests/test_mcap.py",                   # 11.5
    "tests/test_fuzz_job.py",               # 10.8
    "tests/test_core_orientation_poses.py", # 10.5
    "tests/test_replay.py",                 # 10.0
    "tests/test_reliability_input.py",      # 9
    "tests/test_hil_socat.py",              # 8.7
    "tests/test_live_daemon.py",            # 8.4
    "tests/test_metrics.py",                # 8.3
    "tests/test_stuck_joint.py",            # 8.1
    "tests/test_sim_puma_safety.py",        # 8.1
    "tests/test_sim_puma_line.py",          # 6.8
    "tests/test_sim_puma_faults.py",        # 6.0
    "tests/test_gate.py",                   # 7.4
    "tests/test_socket_slots.py",           # 7.4
    "tests/test_cli_upload_files.py",       # 7.4
)


def file_order(nodeid: str) -> int:
    """Sort key of a test's file: its place in SLOW_FIRST, after them all if not listed."""
    path = nodeid.split("::", 1)[0]
    return SLOW_FIRST.index(path) if path in SLOW_FIRST else len(SLOW_FIRST)
