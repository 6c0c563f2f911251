# Prometheus scrape configuration for a facility of loader-rt daemons (one per CAN bus),
# their virtual loaders on test rigs and their bus monitors.
#
# Each daemon runs as the systemd instance loader-rt@NAME with `--metrics ADDR:PORT`
# (see the README, "Operating a facility", and the comments in
# systemd/loader-rt@.service for opening the port). Its series carry loader="NAME"
# (the --config file's name, i.e. the systemd instance, or --metrics-name) and
# axis="pitch|roll|yaw". The exporters set no instance or job label: those are
# Prometheus' own (instance = the target's host:port, job = the job below), so no
# honor_labels is needed, `up` joins every series on instance, and a daemon that is
# down shows as up == 0. The cockpit label below is the target's name in the
# facility: it stays on `up` when the daemon is down (its own series stop), which is
# what the "loader down" alert (deploy/loader-rt-alerts.yml) names.
#
# Port plan used below: cockpit N's daemon listens on 9300 + N, the virtual loaders
# of a test rig (`loader-rt plant --metrics`) on 9400 + N, the bus monitors
# (`loader-rt monitor -i ... --metrics ... --metrics-name NAME`) on 9500 + N; name a
# monitor after the daemon whose bus it watches and its series join the daemon's.

global:
  scrape_interval: 5s      # a 1 kHz loop's counters; 5 s resolves a fault's onset
  scrape_timeout: 4s       # an exposition is rendered at most once a second, between frames
  evaluation_interval: 5s

rule_files:
  - loader-rt-alerts.yml   # deploy/loader-rt-alerts.yml (promtool check rules)

scrape_configs:
  - job_name: loader-rt
    static_configs:
      - targets: [sim-host-1.facility:9301]
        labels: {cockpit: cockpit1-pitchrollyaw, facility: main-hall}
      - targets: [sim-host-1.facility:9302]
        labels: {cockpit: cockpit2-pitchrollyaw, facility: main-hall}
      - targets: [sim-host-2.facility:9303]
        labels: {cockpit: cockpit3-pitchrollyaw, facility: main-hall}
      - targets: [sim-host-2.facility:9304]
        labels: {cockpit: cockpit4-pitchrollyaw, facility: main-hall}
    # For many cockpits, list the targets in files that provisioning writes
    # (reloaded without restarting Prometheus):
    # file_sd_configs:
    #   - files: ["/etc/prometheus/loader-rt-targets/*.yml"]
    #     refresh_interval: 1m
    # with, per file:
    #   - targets: ["sim-host-3.facility:9305"]
    #     labels: {cockpit: cockpit5-pitchrollyaw, facility: annex}

  - job_name: loader-rt-plant   # virtual loaders on a test rig (optional)
    static_configs:
      - targets: [rig-1.facility:9401]
        labels: {cockpit: rig1-plant}

  - job_name: loader-rt-monitor   # bus monitors (`loader-rt monitor --metrics`, optional)
    static_configs:
      - targets: [sim-host-1.facility:9501]
        labels: {cockpit: cockpit1-pitchrollyaw}
