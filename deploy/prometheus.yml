# Prometheus scrape configuration for a facility of loader-rt daemons (one per CAN bus).
#
# Each daemon runs as the systemd instance loader-rt@NAME with `--metrics ADDR:PORT`
# (see the README, "Operating a facility", and the comments in
# systemd/loader-rt@.service for opening the port). Its metrics carry
# instance="NAME" (the --config file's name, i.e. the systemd instance, or
# --metrics-instance) and axis="pitch|roll|yaw".
#
# honor_labels: true keeps that instance label; without it Prometheus would
# overwrite it with the target's host:port and keep ours as exported_instance,
# and the dashboard (deploy/grafana/loader-rt.json) groups by instance.
#
# Port plan used below: cockpit N's daemon listens on 9300 + N, the virtual
# loaders of a test rig (`loader-rt plant --metrics`) on 9400 + N.

global:
  scrape_interval: 5s      # a 1 kHz loop's counters; 5 s resolves a fault's onset
  scrape_timeout: 4s       # a scrape is rendered between frames: a few ms
  evaluation_interval: 5s

scrape_configs:
  - job_name: loader-rt
    honor_labels: true
    static_configs:
      - targets:
          - sim-host-1.facility:9301   # loader-rt@cockpit1-pitchrollyaw
          - sim-host-1.facility:9302   # loader-rt@cockpit2-pitchrollyaw
          - sim-host-2.facility:9303   # loader-rt@cockpit3-pitchrollyaw
          - sim-host-2.facility:9304   # loader-rt@cockpit4-pitchrollyaw
        labels:
          facility: main-hall
    # For many cockpits, list the targets in a file that provisioning writes
    # (reloaded without restarting Prometheus):
    # file_sd_configs:
    #   - files: ["/etc/prometheus/loader-rt-targets/*.yml"]
    #     refresh_interval: 1m
    # with, per file:
    #   - targets: ["sim-host-3.facility:9305"]
    #     labels: {facility: annex}

  - job_name: loader-rt-plant   # virtual loaders on a test rig (optional)
    honor_labels: true
    static_configs:
      - targets:
          - rig-1.facility:9401
