# One sweep run per index: index i is point i / SEEDS with seed
# i % SEEDS + 1, so completions must be points x SEEDS. Each index trains
# its run, evaluates it beside the PID and appends its rows to results.csv
# on the shared volume (concurrent indices are safe: see eeac/src/sweep.rs).
# A failed index is retried on its own; a retried index whose run had
# finished only evaluates it again, an unfinished one restarts it. Build the
# summary afterwards with collect.yaml.
apiVersion: batch/v1
kind: Job
metadata:
  name: eeac-sweep
  labels:
    app.kubernetes.io/component: sweep
spec:
  completionMode: Indexed
  completions: 6
  parallelism: 4
  backoffLimit: 12
  template:
    metadata:
      labels:
        app.kubernetes.io/name: eeac
        app.kubernetes.io/component: sweep
    spec:
      restartPolicy: OnFailure
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
      containers:
        - name: sweep
          image: eeac
          command: ["/bin/sh", "-c"]
          args:
            - >-
              exec eeac sweep --grid /etc/eeac/sweep/grid.toml --seeds "$SEEDS"
              --out /sweeps/sweep --jobs 1 --quiet
              --point "$((JOB_COMPLETION_INDEX / SEEDS))"
              --seed "$((JOB_COMPLETION_INDEX % SEEDS + 1))"
          env:
            # Must stay the first entry: kustomization.yaml patches it.
            - name: SEEDS
              value: "3"
          resources:
            requests:
              cpu: "1"
              memory: 512Mi
            limits:
              cpu: "1"
              memory: 2Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: sweeps
              mountPath: /sweeps
            - name: grid
              mountPath: /etc/eeac/sweep
              readOnly: true
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: sweeps
          persistentVolumeClaim:
            claimName: eeac-sweeps
        - name: grid
          configMap:
            name: eeac-sweep-grid
        - name: tmp
          emptyDir: {}
