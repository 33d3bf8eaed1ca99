# iamri-server replicas on one PostgreSQL template store. Overlays set the namespace, the image,
# the replica bounds and the real Secret (see ../overlays/example).
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
labels:
  - pairs:
      app.kubernetes.io/name: iamri
    includeSelectors: true
resources:
  - configmap.yaml
  - secret.yaml
  - deployment.yaml
  - service.yaml
  - service-headless.yaml
  - hpa.yaml
  - pdb.yaml
