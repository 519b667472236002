# The sweep's directory, written by every index at once: it needs a volume
# that several nodes can mount (ReadWriteMany: NFS, CephFS, ...).
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: eeac-sweeps
spec:
  accessModes:
    - ReadWriteMany
  resources:
    requests:
      storage: 10Gi
