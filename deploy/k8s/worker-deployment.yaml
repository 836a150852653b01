# Workers: stateless, any number. A scaled-down worker gets SIGTERM, finishes and reports
# the units it holds, then exits; the grace period is far longer than a unit takes (units
# are a tile of 64 samples by default: well under a second to a few seconds).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: rackfocus-worker
  labels:
    app.kubernetes.io/name: rackfocus-worker
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: rackfocus-worker
  template:
    metadata:
      labels:
        app.kubernetes.io/name: rackfocus-worker
    spec:
      terminationGracePeriodSeconds: 120
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        # The secrets below are group-owned by it, so this user can read them at 0400.
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: worker
          image: rackfocus:local
          imagePullPolicy: IfNotPresent
          args:
            - worker
            - --coordinator=https://rackfocus-coordinator:7878
            - --tls-ca=/secrets/tls/ca.crt
            - --token-file=/secrets/tokens/worker-token
            - --metrics-listen=0.0.0.0:9100
            - --metrics-token-file=/secrets/tokens/metrics-token
            - --log-format=json
          ports:
            - name: metrics
              containerPort: 9100
          resources:
            # The autoscaler scales on CPU against this request: one core a pod.
            requests:
              cpu: "1"
              memory: 512Mi
            limits:
              memory: 4Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            # SQLite's and the runtime's scratch files; the root file system is read-only.
            - name: tmp
              mountPath: /tmp
            - name: tokens
              mountPath: /secrets/tokens
              readOnly: true
            - name: tls
              mountPath: /secrets/tls
              readOnly: true
      volumes:
        - name: tmp
          emptyDir: {}
        - name: tokens
          secret:
            secretName: rackfocus-tokens
            # Owner-read only (256 is 0400 in octal); fsGroup adds the pod's own group.
            defaultMode: 256
            items:
              - key: worker-token
                path: worker-token
              - key: metrics-token
                path: metrics-token
        - name: tls
          secret:
            secretName: rackfocus-tls
            defaultMode: 256
            items:
              - key: ca.crt
                path: ca.crt
