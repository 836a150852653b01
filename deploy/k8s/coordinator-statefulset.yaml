# One coordinator, its durable state (jobs, merge progress, scene bundles) and finished
# frames on a persistent volume: a rescheduled pod resumes every unfinished job.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: rackfocus-coordinator
  labels:
    app.kubernetes.io/name: rackfocus-coordinator
spec:
  serviceName: rackfocus-coordinator
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: rackfocus-coordinator
  template:
    metadata:
      labels:
        app.kubernetes.io/name: rackfocus-coordinator
    spec:
      # SIGTERM writes the last checkpoint; a large frame's sums take a few seconds.
      terminationGracePeriodSeconds: 60
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: coordinator
          image: rackfocus:local
          imagePullPolicy: IfNotPresent
          args:
            - coordinator
            - --listen=0.0.0.0:7878
            - --output-dir=/data/jobs
            - --state-dir=/data/state
            - --worker-token-file=/secrets/tokens/worker-token
            - --client-token-file=/secrets/tokens/client-token
            - --tls-cert=/secrets/tls/tls.crt
            - --tls-key=/secrets/tls/tls.key
            - --metrics-listen=0.0.0.0:9100
            - --metrics-token-file=/secrets/tokens/metrics-token
            - --http=0.0.0.0:8080
            - --log-format=json
            - --max-memory=3G
          env:
            # For the probes' `rackfocus health`, run inside this container.
            - name: RACKFOCUS_COORDINATOR
              value: https://localhost:7878
            - name: RACKFOCUS_TLS_CA
              value: /secrets/tls/ca.crt
          ports:
            - name: grpc
              containerPort: 7878
            - name: metrics
              containerPort: 9100
            - name: http
              containerPort: 8080
          # Kubernetes' own gRPC probe speaks neither TLS nor tokens: the probes run
          # `rackfocus health`, which does (health itself needs no token).
          readinessProbe:
            exec:
              command: ["rackfocus", "health", "--timeout=3"]
            initialDelaySeconds: 2
            periodSeconds: 5
            timeoutSeconds: 5
            failureThreshold: 2
          livenessProbe:
            exec:
              command: ["rackfocus", "health", "--timeout=3"]
            initialDelaySeconds: 10
            periodSeconds: 10
            timeoutSeconds: 5
            failureThreshold: 6
          resources:
            requests:
              cpu: 500m
              memory: 1Gi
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
            - name: data
              mountPath: /data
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
        - name: tls
          secret:
            secretName: rackfocus-tls
            defaultMode: 256
  volumeClaimTemplates:
    - metadata:
        name: data
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests:
            storage: 20Gi
