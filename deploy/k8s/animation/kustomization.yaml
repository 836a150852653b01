# A one-off animation without a farm: an Indexed Job whose pod K renders frame K + 1 with
# `rackfocus render --frame`, every frame the same bits as on a farm or a laptop.
# `kubectl apply -k deploy/k8s/animation` after creating the scene's ConfigMap
# (docs/deploy.md); set `completions` to the animation's frame count.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: rackfocus
labels:
  - pairs:
      app.kubernetes.io/part-of: rackfocus
resources:
  - frames-volume.yaml
  - render-job.yaml
