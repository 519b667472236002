# A training run on Kubernetes: `kubectl apply -k deploy/k8s` (README "Run on
# a cluster"). The knobs:
#
# - the actor count: `value` in the patch below (the actors' Job
#   completions; kustomize's `replicas` does not apply to Jobs). The
#   replacements copy it into the actors' parallelism and the learner's
#   --actors, so the two cannot disagree;
# - the run's configuration: run.toml (becomes the ConfigMap eeac-run);
# - the image: `images` below.
#
# The Secrets eeac-auth (key `token`), eeac-tls and eeac-actor-tls (keys
# tls.crt, tls.key, ca.crt) are made by hand, never committed (README).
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
  - namespace.yaml
  - pvc.yaml
  - learner.yaml
  - service.yaml
  - actors.yaml
  - evaluator.yaml
configMapGenerator:
  - name: eeac-run
    files:
      - run.toml
images:
  - name: eeac
    newName: eeac
    newTag: 0.1.0
patches:
  # The actor count.
  - target:
      kind: Job
      name: eeac-actors
    patch: |-
      - op: replace
        path: /spec/completions
        value: 2
replacements:
  - source:
      kind: Job
      name: eeac-actors
      fieldPath: spec.completions
    targets:
      - select:
          kind: Job
          name: eeac-actors
        fieldPaths:
          - spec.parallelism
      - select:
          kind: Job
          name: eeac-learner
        fieldPaths:
          - spec.template.spec.containers.[name=learner].env.[name=EEAC_ACTORS].value
