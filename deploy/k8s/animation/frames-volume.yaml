# Where every pod of the Job writes its frame: shared by all of them at once.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: rackfocus-frames
spec:
  accessModes: ["ReadWriteMany"]
  resources:
    requests:
      storage: 10Gi
