# A pod that mounts the run volume read-only, to copy a finished run's
# checkpoints out after the learner's Job has ended (README "Run on a
# cluster"):
#   kubectl apply -n eeac -f deploy/k8s/inspect.yaml
#   kubectl cp eeac/eeac-inspect:/runs/run/checkpoints ./checkpoints
#   kubectl delete -n eeac pod eeac-inspect
apiVersion: v1
kind: Pod
metadata:
  name: eeac-inspect
  labels:
    app.kubernetes.io/name: eeac
    app.kubernetes.io/component: inspect
spec:
  restartPolicy: Never
  securityContext:
    runAsNonRoot: true
    runAsUser: 10001
    runAsGroup: 10001
  containers:
    - name: inspect
      image: eeac:0.1.0
      command: ["sleep", "3600"]
      resources:
        requests:
          cpu: 50m
          memory: 32Mi
        limits:
          cpu: 200m
          memory: 128Mi
      securityContext:
        allowPrivilegeEscalation: false
        readOnlyRootFilesystem: true
        capabilities:
          drop: ["ALL"]
      volumeMounts:
        - name: runs
          mountPath: /runs
          readOnly: true
  volumes:
    - name: runs
      persistentVolumeClaim:
        claimName: eeac-runs
        readOnly: true
