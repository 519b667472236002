# The learner's stable name: actors dial https://eeac-learner:50051, and the
# learner's TLS certificate must carry this name (README).
apiVersion: v1
kind: Service
metadata:
  name: eeac-learner
  labels:
    app.kubernetes.io/component: learner
spec:
  selector:
    app.kubernetes.io/name: eeac
    app.kubernetes.io/component: learner
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      appProtocol: grpc
    - name: metrics
      port: 9464
      targetPort: metrics
