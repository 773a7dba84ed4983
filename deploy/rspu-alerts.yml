groups:
  - name: rspu
    rules:
      - alert: RspuCameraDown
        expr: rspu_source_up == 0
        for: 30s
        labels: {severity: page}
        annotations: {summary: "rspu camera stream down on {{ $labels.instance }}"}
      - alert: RspuLatencyBudget
        expr: histogram_quantile(0.99, sum by (le) (rate(rspu_frame_latency_seconds_bucket[5m]))) > 0.09
        for: 5m
        labels: {severity: warn}
        annotations: {summary: "p99 capture-to-publish latency above the 90 ms budget"}
      - alert: RspuPipelineBehind
        expr: rate(rspu_frames_total{outcome="dropped"}[5m]) > 0.5
        for: 5m
        labels: {severity: warn}
        annotations: {summary: "frames dropped because the pipeline is slower than the camera"}
      - alert: RspuWorkerRestarts
        expr: increase(rspu_worker_restarts_total[15m]) > 2
        labels: {severity: warn}
        annotations: {summary: "vision worker restarting"}
