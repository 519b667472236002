# The actors as an indexed Job: one pod per index, the index is the actor id
# (--id), so a restarted actor takes its own id (and random streams) back.
# An actor exits 0 when the learner says training is over, which completes
# its index; the Job ends when every index has. A failed actor is retried
# with the same index (restartPolicy OnFailure, backoffLimit).
apiVersion: batch/v1
kind: Job
metadata:
  name: eeac-actors
  labels:
    app.kubernetes.io/component: actor
spec:
  completionMode: Indexed
  # The actor count: set in kustomization.yaml, copied to parallelism.
  completions: 2
  parallelism: 2
  backoffLimit: 40
  template:
    metadata:
      labels:
        app.kubernetes.io/name: eeac
        app.kubernetes.io/component: actor
    spec:
      restartPolicy: OnFailure
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
      containers:
        - name: actor
          image: eeac
          command: ["eeac-restartable"]
          args:
            - actor
            - --learner=https://eeac-learner:50051
            - --transport=grpc
            - --id=$(JOB_COMPLETION_INDEX)
            - --tls-ca=/etc/eeac/tls/ca.crt
            - --tls-cert=/etc/eeac/tls/tls.crt
            - --tls-key=/etc/eeac/tls/tls.key
          env:
            - name: EEAC_AUTH_TOKEN
              valueFrom:
                secretKeyRef:
                  name: eeac-auth
                  key: token
          # An actor serves nothing, so there is nothing to probe: it exits
          # non-zero on a refusal a retry cannot fix, and reconnects with
          # backoff while the learner is away.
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
            - name: tls
              mountPath: /etc/eeac/tls
              readOnly: true
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: tls
          secret:
            secretName: eeac-actor-tls
        - name: tmp
          emptyDir: {}
