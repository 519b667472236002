# A sweep on Kubernetes: `kubectl apply -k deploy/k8s/sweep`, then, when the
# Job is complete, `kubectl apply -n eeac -f deploy/k8s/sweep/collect.yaml`
# (README "Sweeps on the cluster"). The knobs: grid.toml (ConfigMap
# eeac-sweep-grid), and in the patch below the Job's completions (points x
# seeds of that grid) and SEEDS.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: eeac
labels:
  - pairs:
      app.kubernetes.io/name: eeac
      app.kubernetes.io/part-of: eeac
    includeSelectors: false
    includeTemplates: true
resources:
  - pvc.yaml
  - sweep.yaml
configMapGenerator:
  - name: eeac-sweep-grid
    files:
      - grid.toml
images:
  - name: eeac
    newName: eeac
    newTag: 0.1.0
patches:
  # grid.toml has 2 points; 3 seeds each: 6 indices.
  - target:
      kind: Job
      name: eeac-sweep
    patch: |-
      - op: replace
        path: /spec/completions
        value: 6
      - op: replace
        path: /spec/template/spec/containers/0/env/0/value
        value: "3"
