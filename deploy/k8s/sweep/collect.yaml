# After eeac-sweep is complete: builds summary.md and the MAE-energy figure
# from the sweep's results.csv. Apply with
#   kubectl apply -n eeac -f deploy/k8s/sweep/collect.yaml
# (outside the kustomization so it runs only once the points are done).
apiVersion: batch/v1
kind: Job
metadata:
  name: eeac-sweep-collect
  labels:
    app.kubernetes.io/name: eeac
    app.kubernetes.io/component: sweep-collect
spec:
  backoffLimit: 2
  template:
    metadata:
      labels:
        app.kubernetes.io/name: eeac
        app.kubernetes.io/component: sweep-collect
    spec:
      restartPolicy: OnFailure
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
      containers:
        - name: collect
          image: eeac:0.1.0
          args: ["sweep", "--out", "/sweeps/sweep", "--collect"]
          resources:
            requests:
              cpu: 500m
              memory: 256Mi
            limits:
              cpu: "1"
              memory: 1Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: sweeps
              mountPath: /sweeps
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: sweeps
          persistentVolumeClaim:
            claimName: eeac-sweeps
        - name: tmp
          emptyDir: {}
