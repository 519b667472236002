# The learner's run directory: config.toml, progress.csv, checkpoints/. It
# outlives the learner's pods, so a restarted learner resumes from it and
# the finished run's checkpoints stay readable.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: eeac-runs
spec:
  accessModes:
    - ReadWriteOnce
  resources:
    requests:
      storage: 5Gi
