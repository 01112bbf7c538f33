# Example Prometheus alerting rules for gridlock (docs/OPERATIONS.md). Load them with
#   rule_files: ["alerts.yml"]
# and adjust the thresholds to the network: the split distance depends on the radars'
# noise and ranges, a radar's silence on its scan period and traffic.
groups:
  - name: gridlock
    rules:
      # An accepted estimate moved beyond registration.bias_change_sigmas from its
      # baseline: a re-aligned antenna, a replaced encoder, a moved site survey.
      - alert: GridlockBiasChange
        expr: increase(gridlock_bias_changes_total[15m]) > 0
        labels:
          severity: warning
        annotations:
          summary: "Radar {{ $labels.radar }}: {{ $labels.parameter }} changed"
          description: "GET /api/v1/bias_changes?radar={{ $labels.radar }} has the values, the runs and the size in sigmas."

      # A radar that was sending plots has stopped (its counter exists but no longer
      # moves): its corrections age, and its neighbours lose pairs.
      - alert: GridlockRadarSilent
        expr: rate(gridlock_plots_accepted_total[5m]) == 0
        for: 5m
        labels:
          severity: critical
        annotations:
          summary: "Radar {{ $labels.radar }} has sent no accepted plot for 5 minutes"
          description: "Check the station's link, its authentication and gridlock_ingest_rejected_total{radar=\"{{ $labels.radar }}\"}."

      # Targets split again: the corrected pictures of one aircraft drift apart, while
      # the corrections in force stay (a bias that changed faster than the detector, a
      # radar whose estimate is no longer accepted).
      - alert: GridlockSplitDistanceRising
        expr: |
          gridlock_split_distance_meters{kind="corrected",statistic="median"} > 150
          and deriv(gridlock_split_distance_meters{kind="corrected",statistic="median"}[30m]) > 0
        for: 15m
        labels:
          severity: warning
        annotations:
          summary: "Corrected split distance {{ $value | humanize }} m and rising"
          description: "Compare with the raw split distance and the radars' statuses on the dashboard."

      # A registration run failed (storage, or the task): corrections stay as they were.
      - alert: GridlockRegistrationFailed
        expr: increase(gridlock_registration_runs_total{outcome="failed"}[15m]) > 0
        labels:
          severity: critical
        annotations:
          summary: "A gridlock registration run failed"
          description: "The service log has the error (\"registration run failed\"); /readyz reports storage."
