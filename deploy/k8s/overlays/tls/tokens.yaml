# The role tokens file of Secret iamri-secrets, mounted and passed to --auth-tokens (JSON patch,
# appended to the container of the base and ../../components/tls).
- op: add
  path: /spec/template/spec/containers/0/args/-
  value: --auth-tokens=/etc/iamri/auth/tokens
- op: add
  path: /spec/template/spec/containers/0/volumeMounts/-
  value: {name: auth, mountPath: /etc/iamri/auth, readOnly: true}
- op: add
  path: /spec/template/spec/volumes/-
  value: {name: auth, secret: {secretName: iamri-secrets, items: [{key: auth-tokens, path: tokens}]}}
