# Alert rules for a facility of loader-rt daemons (deploy/prometheus.yml loads them).
# Checked by `promtool check rules deploy/loader-rt-alerts.yml` (tests/test_metrics_promtool.py).
#
# Every series of loader-rt carries loader="NAME" (the daemon's configuration name);
# `up` carries the scraper's labels (job, instance, and the target's cockpit label).
# Thresholds are the project's own: the bus budget is each daemon's bus.load_limit
# (exported as loader_rt_bus_load_limit_ratio), missed and late frames a share of the
# frames run, a stale flight link the flight model's own verdict.

groups:
  - name: loader-rt
    rules:
      - alert: LoaderRtDown
        expr: up{job=~"loader-rt.*"} == 0
        for: 30s
        labels:
          severity: critical
        annotations:
          summary: "{{ $labels.job }} {{ $labels.cockpit }} ({{ $labels.instance }}) is down"
          description: >-
            Prometheus cannot scrape {{ $labels.instance }} for 30 s: the daemon (or plant,
            or monitor) is not running or not reachable. A loader without its feel computer
            goes to its safe state on its own watchdog.

      - alert: LoaderRtFramesMissed
        expr: >-
          rate(loader_rt_frames_missed_total[1m])
            > 0.001 * rate(loader_rt_frames_total[1m])
        for: 1m
        labels:
          severity: warning
        annotations:
          summary: "{{ $labels.loader }} misses frames"
          description: >-
            More than 0.1 % of the frames of {{ $labels.loader }} never ran (woke too late)
            over the last minute: the host cannot hold the frame period (see --fifo, --cpus).

      - alert: LoaderRtFramesLate
        expr: >-
          rate(loader_rt_frame_overruns_total[1m])
            > 0.01 * rate(loader_rt_frames_total[1m])
        for: 1m
        labels:
          severity: warning
        annotations:
          summary: "{{ $labels.loader }} frames run late"
          description: >-
            More than 1 % of the frames of {{ $labels.loader }} ran past the next deadline
            over the last minute (overruns).

      - alert: LoaderRtAxisNotRunning
        expr: loader_rt_axis_phase{loader_rt_axis_phase="running"} == 0
        for: 30s
        labels:
          severity: critical
        annotations:
          summary: "{{ $labels.loader }} {{ $labels.axis }} is not running"
          description: >-
            The {{ $labels.axis }} axis of {{ $labels.loader }} has not been in the running
            phase (feel law engaged, the loader confirming it) for 30 s: safe, latched
            (operator re-arm: SIGUSR1), or never engaged. See loader_rt_axis_phase.

      - alert: LoaderRtBusLoadAboveBudget
        expr: >-
          sum by (loader) (rate(loader_rt_bus_wire_bytes_worst_case_total[1m]))
            / on (loader) loader_rt_bus_capacity_bytes_per_second
            > on (loader) loader_rt_bus_load_limit_ratio
        for: 1m
        labels:
          severity: warning
        annotations:
          summary: "{{ $labels.loader }} bus load above its budget"
          description: >-
            The worst-case bus load {{ $labels.loader }} sees ({{ $value | humanizePercentage }})
            is above its bus.load_limit over the last minute: another sender on the bus, or
            a configuration that should have been refused.

      - alert: LoaderRtLogFailing
        expr: loader_rt_log_failed == 1
        labels:
          severity: warning
        annotations:
          summary: "{{ $labels.loader }} cannot write its log"
          description: >-
            The frame log of {{ $labels.loader }} failed (disk full, I/O error): the run goes
            on without a record (--log-failure continue) and will end with exit code 6.

      - alert: LoaderRtFlightLinkStale
        expr: loader_rt_flight_link_state{loader_rt_flight_link_state=~"held|faded"} == 1
        for: 5s
        labels:
          severity: warning
        annotations:
          summary: "{{ $labels.loader }} flight link {{ $labels.loader_rt_flight_link_state }}"
          description: >-
            No fresh, plausible flight data reaches {{ $labels.loader }} from its simulator:
            the last state is held, then the feel fades to the static feel
            (loader_rt_flight_link_age_seconds, loader_rt_flight_feel_blend).

      - alert: LoaderRtMonitorVerdicts
        expr: >-
          increase(loader_rt_monitor_verdicts_total{verdict=~"lost|e2e|stopped|errors"}[5m]) > 0
        labels:
          severity: warning
        annotations:
          summary: "monitor {{ $labels.loader }}: {{ $labels.verdict }} on the bus"
          description: >-
            The bus monitor {{ $labels.loader }} counted {{ $value }} {{ $labels.verdict }}
            verdicts over the last 5 minutes.
