# The base's container with TLS, tokens and the health port (args are replaced whole).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: iamri
spec:
  template:
    spec:
      containers:
        - name: iamri-server
          args:
            - --store=$(IAMRI_STORE)
            - --workers=$(IAMRI_WORKERS)
            - --queue-depth=$(IAMRI_QUEUE_DEPTH)
            - --max-templates=$(IAMRI_MAX_TEMPLATES)
            - --grace-period=$(IAMRI_GRACE_PERIOD)
            - --resync-interval=$(IAMRI_RESYNC_INTERVAL)
            - --log-level=$(IAMRI_LOG_LEVEL)
            - --tls-cert=/etc/iamri/tls/tls.crt
            - --tls-key=/etc/iamri/tls/tls.key
            - --auth-tokens=/etc/iamri/auth/tokens
            - --health-port=50052
          ports:
            - name: health
              containerPort: 50052
          readinessProbe:
            grpc:
              port: 50052
          livenessProbe:
            grpc:
              port: 50052
          volumeMounts:
            - name: auth
              mountPath: /etc/iamri/auth
              readOnly: true
      volumes:
        - name: auth
          secret:
            secretName: iamri-secrets
            items:
              - key: auth-tokens
                path: tokens
