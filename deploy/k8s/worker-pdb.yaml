# Voluntary disruptions (node drains) take workers a few at a time.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: rackfocus-worker
spec:
  maxUnavailable: 25%
  selector:
    matchLabels:
      app.kubernetes.io/name: rackfocus-worker
