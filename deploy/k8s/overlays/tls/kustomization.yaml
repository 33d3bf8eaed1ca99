# TLS and role tokens on top of the base: the server presents the certificate of Secret
# iamri-secrets (tls.crt / tls.key), every call needs a bearer token of the tokens file
# (auth-tokens, lines `ROLE SHA256HEX [NAME]`), and the probes use the plaintext health port
# (Kubernetes' gRPC probes cannot speak TLS; that port answers nothing but health).
# Put the three files beside this one (never commit them), then
#   kubectl apply -k deploy/k8s/overlays/tls
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../../base
secretGenerator:
  - name: iamri-secrets
    behavior: merge
    files:
      - tls.crt
      - tls.key
      - auth-tokens
patches:
  - path: tls.yaml
