# Appended to the base's container (JSON patch: the base's flags stay as they are).
- op: add
  path: /spec/template/spec/containers/0/args/-
  value: --tls-cert=/etc/iamri/tls/tls.crt
- op: add
  path: /spec/template/spec/containers/0/args/-
  value: --tls-key=/etc/iamri/tls/tls.key
- op: add
  path: /spec/template/spec/containers/0/args/-
  value: --health-port=50052
- op: add
  path: /spec/template/spec/containers/0/ports/-
  value: {name: health, containerPort: 50052}
- op: replace
  path: /spec/template/spec/containers/0/readinessProbe/grpc/port
  value: 50052
- op: replace
  path: /spec/template/spec/containers/0/livenessProbe/grpc/port
  value: 50052
- op: add
  path: /spec/template/spec/containers/0/volumeMounts/-
  value: {name: tls, mountPath: /etc/iamri/tls, readOnly: true}
- op: add
  path: /spec/template/spec/volumes/-
  value: {name: tls, secret: {secretName: iamri-tls}}
