# The learner as a Job: it ends when training finishes (exit 0). A killed
# container is restarted in place (restartPolicy OnFailure) and a lost pod
# is replaced (backoffLimit); either way --resume-if-any continues from the
# newest valid checkpoint on the volume. eeac-restartable turns a SIGTERM
# stop (eeac: checkpoint, exit 0) into exit 143, so an evicted learner is
# started again instead of counted as finished.
apiVersion: batch/v1
kind: Job
metadata:
  name: eeac-learner
  labels:
    app.kubernetes.io/component: learner
spec:
  backoffLimit: 20
  template:
    metadata:
      labels:
        app.kubernetes.io/name: eeac
        app.kubernetes.io/component: learner
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9464"
        prometheus.io/path: /metrics
    spec:
      restartPolicy: OnFailure
      # eeac finishes the current update and writes a checkpoint on SIGTERM.
      terminationGracePeriodSeconds: 60
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
      containers:
        - name: learner
          image: eeac
          command: ["eeac-restartable"]
          args:
            - learner
            - --listen=0.0.0.0:50051
            - --health-listen=0.0.0.0:50052
            - --metrics-listen=0.0.0.0:9464
            - --out=/runs/run
            - --config=/etc/eeac/run/run.toml
            - --actors=$(EEAC_ACTORS)
            - --resume-if-any
            # After the run: 10 minutes to pull the final checkpoint over the
            # Service (eeac checkpoints pull --step latest) and for the
            # evaluator to finish, then the Job completes.
            - --linger-s=600
            # Actors are on other pods: the shared-memory plane is of no use.
            - --no-shm
            - --tls-cert=/etc/eeac/tls/tls.crt
            - --tls-key=/etc/eeac/tls/tls.key
            # A client CA: mutual TLS, every actor presents a certificate.
            - --tls-ca=/etc/eeac/tls/ca.crt
          env:
            - name: EEAC_ACTORS
              value: "2"
            - name: EEAC_AUTH_TOKEN
              valueFrom:
                secretKeyRef:
                  name: eeac-auth
                  key: token
          ports:
            - name: grpc
              containerPort: 50051
            - name: health
              containerPort: 50052
            - name: metrics
              containerPort: 9464
          # Native gRPC probes speak neither TLS nor tokens: they ask the
          # plaintext health-only port (--health-listen).
          readinessProbe:
            grpc:
              port: 50052
            periodSeconds: 5
          livenessProbe:
            grpc:
              port: 50052
            initialDelaySeconds: 10
            periodSeconds: 10
            failureThreshold: 6
          resources:
            requests:
              cpu: "1"
              memory: 512Mi
            limits:
              cpu: "2"
              memory: 2Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: runs
              mountPath: /runs
            - name: run-config
              mountPath: /etc/eeac/run
              readOnly: true
            - name: tls
              mountPath: /etc/eeac/tls
              readOnly: true
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: runs
          persistentVolumeClaim:
            claimName: eeac-runs
        - name: run-config
          configMap:
            name: eeac-run
        - name: tls
          secret:
            secretName: eeac-tls
        - name: tmp
          emptyDir: {}
