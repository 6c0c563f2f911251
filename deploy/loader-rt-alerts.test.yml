# Unit tests of deploy/loader-rt-alerts.yml: `promtool test rules deploy/loader-rt-alerts.test.yml`
# (run by tests/test_metrics_promtool.py). Synthetic series at the scrape interval; each
# alert fires on the fault and stays silent on the healthy twin beside it.

rule_files: [loader-rt-alerts.yml]
evaluation_interval: 5s

tests:
  - interval: 5s
    input_series:
      - series: 'up{job="loader-rt",instance="h:9301",cockpit="c1"}'
        values: '1 1 1 0x30'
      - series: 'up{job="loader-rt",instance="h:9302",cockpit="c2"}'
        values: '1x33'
      # 1 kHz: 5000 frames per scrape; c1 misses 10 of them (0.2 %), c2 one (0.02 %)
      - series: 'loader_rt_frames_total{loader="c1"}'
        values: '0+5000x30'
      - series: 'loader_rt_frames_missed_total{loader="c1"}'
        values: '0+10x30'
      - series: 'loader_rt_frames_total{loader="c2"}'
        values: '0+5000x30'
      - series: 'loader_rt_frames_missed_total{loader="c2"}'
        values: '0+1x30'
      - series: 'loader_rt_frame_overruns_total{loader="c1"}'
        values: '0+100x30'
      - series: 'loader_rt_frame_overruns_total{loader="c2"}'
        values: '0+10x30'
    alert_rule_test:
      - eval_time: 2m
        alertname: LoaderRtDown
        exp_alerts:
          - exp_labels: {severity: critical, job: loader-rt, instance: "h:9301", cockpit: c1}
            exp_annotations:
              summary: "loader-rt c1 (h:9301) is down"
              description: "Prometheus cannot scrape h:9301 for 30 s: the daemon (or plant, or monitor) is not running or not reachable. A loader without its feel computer goes to its safe state on its own watchdog."
      - eval_time: 2m
        alertname: LoaderRtFramesMissed
        exp_alerts:
          - exp_labels: {severity: warning, loader: c1}
            exp_annotations:
              summary: "c1 misses frames"
              description: "More than 0.1 % of the frames of c1 never ran (woke too late) over the last minute: the host cannot hold the frame period (see --fifo, --cpus)."
      - eval_time: 2m
        alertname: LoaderRtFramesLate
        exp_alerts:
          - exp_labels: {severity: warning, loader: c1}
            exp_annotations:
              summary: "c1 frames run late"
              description: "More than 1 % of the frames of c1 ran past the next deadline over the last minute (overruns)."

  - interval: 5s
    input_series:
      - series: 'loader_rt_axis_phase{loader="c1",axis="pitch",loader_rt_axis_phase="running"}'
        values: '1 1 1 0x37'
      - series: 'loader_rt_axis_phase{loader="c1",axis="roll",loader_rt_axis_phase="running"}'
        values: '1x40'
      # the bus: 1 Mbit/s = 125000 bytes/s; c1 sees 112500 bytes/s worst case (90 %),
      # c2 50000 (40 %), both against an 80 % budget
      - series: 'loader_rt_bus_wire_bytes_worst_case_total{loader="c1",direction="rx"}'
        values: '0+312500x40'
      - series: 'loader_rt_bus_wire_bytes_worst_case_total{loader="c1",direction="tx"}'
        values: '0+250000x40'
      - series: 'loader_rt_bus_wire_bytes_worst_case_total{loader="c2",direction="rx"}'
        values: '0+250000x40'
      - series: 'loader_rt_bus_capacity_bytes_per_second{loader="c1"}'
        values: '125000x40'
      - series: 'loader_rt_bus_capacity_bytes_per_second{loader="c2"}'
        values: '125000x40'
      - series: 'loader_rt_bus_load_limit_ratio{loader="c1"}'
        values: '0.8x40'
      - series: 'loader_rt_bus_load_limit_ratio{loader="c2"}'
        values: '0.8x40'
      - series: 'loader_rt_log_failed{loader="c1"}'
        values: '0 0 1x37'
      - series: 'loader_rt_log_failed{loader="c2"}'
        values: '0x39'
      - series: 'loader_rt_flight_link_state{loader="c1",loader_rt_flight_link_state="held"}'
        values: '0 0 1x37'
      - series: 'loader_rt_flight_link_state{loader="c1",loader_rt_flight_link_state="live"}'
        values: '1 1 0x37'
      - series: 'loader_rt_flight_link_state{loader="c2",loader_rt_flight_link_state="held"}'
        values: '0x39'
      - series: 'loader_rt_flight_link_state{loader="c2",loader_rt_flight_link_state="live"}'
        values: '1x39'
      - series: 'loader_rt_monitor_verdicts_total{loader="c1",verdict="stopped"}'
        values: '0 0 1x37'
      - series: 'loader_rt_monitor_verdicts_total{loader="c1",verdict="late"}'
        values: '0 0 5x37'
      - series: 'loader_rt_monitor_verdicts_total{loader="c2",verdict="stopped"}'
        values: '0x39'
    alert_rule_test:
      - eval_time: 150s
        alertname: LoaderRtAxisNotRunning
        exp_alerts:
          - exp_labels: {severity: critical, loader: c1, axis: pitch, loader_rt_axis_phase: running}
            exp_annotations:
              summary: "c1 pitch is not running"
              description: "The pitch axis of c1 has not been in the running phase (feel law engaged, the loader confirming it) for 30 s: safe, latched (operator re-arm: SIGUSR1), or never engaged. See loader_rt_axis_phase."
      - eval_time: 150s
        alertname: LoaderRtBusLoadAboveBudget
        exp_alerts:
          - exp_labels: {severity: warning, loader: c1}
            exp_annotations:
              summary: "c1 bus load above its budget"
              description: "The worst-case bus load c1 sees (90%) is above its bus.load_limit over the last minute: another sender on the bus, or a configuration that should have been refused."
      - eval_time: 150s
        alertname: LoaderRtLogFailing
        exp_alerts:
          - exp_labels: {severity: warning, loader: c1}
            exp_annotations:
              summary: "c1 cannot write its log"
              description: "The frame log of c1 failed (disk full, I/O error): the run goes on without a record (--log-failure continue) and will end with exit code 6."
      - eval_time: 150s
        alertname: LoaderRtFlightLinkStale
        exp_alerts:
          - exp_labels: {severity: warning, loader: c1, loader_rt_flight_link_state: held}
            exp_annotations:
              summary: "c1 flight link held"
              description: "No fresh, plausible flight data reaches c1 from its simulator: the last state is held, then the feel fades to the static feel (loader_rt_flight_link_age_seconds, loader_rt_flight_feel_blend)."
      - eval_time: 150s
        alertname: LoaderRtMonitorVerdicts
        exp_alerts:
          - exp_labels: {severity: warning, loader: c1, verdict: stopped}
            exp_annotations:
              summary: "monitor c1: stopped on the bus"
              description: "The bus monitor c1 counted 1 stopped verdicts over the last 5 minutes."
