# Busy workers run every core flat out, idle ones sleep: CPU use is the farm's queue.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: rackfocus-worker
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: rackfocus-worker
  minReplicas: 1
  maxReplicas: 32
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 70
  behavior:
    # A unit given back costs its samples again: scale down slowly.
    scaleDown:
      stabilizationWindowSeconds: 300
      policies:
        - type: Pods
          value: 2
          periodSeconds: 60
