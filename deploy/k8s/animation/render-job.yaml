apiVersion: batch/v1
kind: Job
metadata:
  name: rackfocus-animation
  labels:
    app.kubernetes.io/name: rackfocus-animation
spec:
  completionMode: Indexed
  # One pod a frame: the animation's frame count (48 for scenes/focus-pull.toml).
  completions: 48
  parallelism: 4
  # A frame whose pod fails is rendered again, up to this many times.
  backoffLimitPerIndex: 2
  maxFailedIndexes: 0
  template:
    metadata:
      labels:
        app.kubernetes.io/name: rackfocus-animation
    spec:
      restartPolicy: Never
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: render
          image: rackfocus:local
          imagePullPolicy: IfNotPresent
          # Kubernetes sets JOB_COMPLETION_INDEX (from 0); frames count from 1. render
          # writes each file under a temporary name and renames it: a frame is whole or
          # absent, never half-written.
          command: ["/bin/sh", "-c"]
          args:
            - >-
              frame=$((JOB_COMPLETION_INDEX + 1));
              name=$(printf 'frame_%04d' "$frame");
              exec rackfocus render /scene/scene.toml --frame "$frame"
              -o "/frames/$name.exr" --png "/frames/$name.png"
          resources:
            requests:
              cpu: "2"
              memory: 1Gi
            limits:
              memory: 4Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: scene
              mountPath: /scene
              readOnly: true
            - name: frames
              mountPath: /frames
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: scene
          configMap:
            name: rackfocus-scene
        - name: frames
          persistentVolumeClaim:
            claimName: rackfocus-frames
        - name: tmp
          emptyDir: {}
