# The live evaluator: `eeac eval --follow` subscribes to the learner's
# WatchCheckpoints stream, pulls each checkpoint (verified by SHA-256) and
# evaluates it next to the PID into /evals/run (checkpoints.csv, Fig. 7/8).
# It needs no access to the run volume: checkpoints come over gRPC, so its
# results live on a claim of their own. A restarted pod resumes from that
# directory without losing or repeating a row; it exits 0 once the run has
# finished and its last checkpoint is evaluated, which completes the Job.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: eeac-evals
spec:
  accessModes:
    - ReadWriteOnce
  resources:
    requests:
      storage: 1Gi
---
apiVersion: batch/v1
kind: Job
metadata:
  name: eeac-evaluator
  labels:
    app.kubernetes.io/component: evaluator
spec:
  backoffLimit: 20
  template:
    metadata:
      labels:
        app.kubernetes.io/name: eeac
        app.kubernetes.io/component: evaluator
    spec:
      restartPolicy: OnFailure
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
      containers:
        - name: evaluator
          image: eeac
          args:
            - eval
            - --follow
            - --learner=https://eeac-learner:50051
            - --out=/evals/run
            - --episodes=20
            - --tls-ca=/etc/eeac/tls/ca.crt
            - --tls-cert=/etc/eeac/tls/tls.crt
            - --tls-key=/etc/eeac/tls/tls.key
          env:
            - name: EEAC_AUTH_TOKEN
              valueFrom:
                secretKeyRef:
                  name: eeac-auth
                  key: token
          # It serves nothing: nothing to probe. It reconnects with backoff
          # while the learner is away.
          resources:
            requests:
              cpu: "1"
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
            - name: evals
              mountPath: /evals
            - name: tls
              mountPath: /etc/eeac/tls
              readOnly: true
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: evals
          persistentVolumeClaim:
            claimName: eeac-evals
        - name: tls
          secret:
            secretName: eeac-actor-tls
        - name: tmp
          emptyDir: {}
