# TLS and role tokens on top of the base: the server presents the certificate of tls.crt /
# tls.key (Secret iamri-tls, through ../../components/tls, which also moves the probes to the
# plaintext health port), and every call needs a bearer token of the tokens file (auth-tokens,
# lines `ROLE SHA256HEX [NAME]`, merged into Secret iamri-secrets).
# Put the three files beside this one (never commit them), then
#   kubectl apply -k deploy/k8s/overlays/tls
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../../base
components:
  - ../../components/tls
secretGenerator:
  - name: iamri-tls
    type: kubernetes.io/tls
    files:
      - tls.crt
      - tls.key
  - name: iamri-secrets
    behavior: merge
    files:
      - auth-tokens
patches:
  - path: tokens.yaml
    target:
      kind: Deployment
      name: iamri
