# The database URI and TLS material (mounted at /etc/iamri/tls). Placeholders: an overlay
# merges the real values in (secretGenerator, behavior: merge), or a secret manager writes them.
apiVersion: v1
kind: Secret
metadata:
  name: iamri-secrets
type: Opaque
stringData:
  store-uri: "postgresql://iamri:CHANGE-ME@postgres:5432/iamri"
  tls.crt: ""
  tls.key: ""
