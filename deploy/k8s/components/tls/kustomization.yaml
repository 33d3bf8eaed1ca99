# TLS for the server: the certificate and key of Secret iamri-tls (type kubernetes.io/tls)
# mounted at /etc/iamri/tls and passed to --tls-cert / --tls-key, and the probes moved to the
# plaintext health port (Kubernetes' gRPC probes cannot speak TLS; that port answers nothing but
# health, every API call on it is refused UNAUTHENTICATED). The overlay that uses this component
# provides the Secret: generated from files (../../overlays/tls) or written by the cluster's
# certificate manager (../../overlays/example).
apiVersion: kustomize.config.k8s.io/v1alpha1
kind: Component
patches:
  - path: tls.yaml
    target:
      kind: Deployment
      name: iamri
