# A rackfocus farm on Kubernetes: `kubectl apply -k deploy/k8s` (walk-through:
# docs/deploy.md). The Secrets come from files that deploy/make-secrets.sh writes into
# deploy/k8s/secrets/ (never committed).
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: rackfocus
labels:
  - pairs:
      app.kubernetes.io/part-of: rackfocus
resources:
  - namespace.yaml
  - coordinator-service.yaml
  - coordinator-statefulset.yaml
  - worker-deployment.yaml
  - worker-hpa.yaml
  - worker-pdb.yaml
secretGenerator:
  - name: rackfocus-tokens
    files:
      - worker-token=secrets/worker-token
      - client-token=secrets/client-token
      - metrics-token=secrets/metrics-token
  - name: rackfocus-tls
    type: kubernetes.io/tls
    files:
      - tls.crt=secrets/coordinator.crt
      - tls.key=secrets/coordinator.key
      - ca.crt=secrets/ca.crt
