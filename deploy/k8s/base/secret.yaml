# The database URI. A placeholder: an overlay merges the real value in (secretGenerator,
# behavior: merge), or a secret manager writes it.
apiVersion: v1
kind: Secret
metadata:
  name: iamri-secrets
type: Opaque
stringData:
  store-uri: "postgresql://iamri:CHANGE-ME@postgres:5432/iamri"
