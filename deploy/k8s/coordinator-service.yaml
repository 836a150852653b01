# The coordinator's stable name, rackfocus-coordinator.rackfocus.svc, for workers and
# clients inside the cluster (the certificate from make-secrets.sh carries it). Headless:
# it is also the StatefulSet's governing service, and there is one coordinator.
apiVersion: v1
kind: Service
metadata:
  name: rackfocus-coordinator
  labels:
    app.kubernetes.io/name: rackfocus-coordinator
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/name: rackfocus-coordinator
  ports:
    - name: grpc
      port: 7878
      targetPort: grpc
      appProtocol: grpc
    - name: metrics
      port: 9100
      targetPort: metrics
    # The live view (TLS; the page asks for a client token).
    - name: http
      port: 8080
      targetPort: http
