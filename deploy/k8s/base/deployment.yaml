apiVersion: apps/v1
kind: Deployment
metadata:
  name: iamri
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/component: server
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxUnavailable: 0
      maxSurge: 1
  template:
    metadata:
      labels:
        app.kubernetes.io/component: server
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9464"
        prometheus.io/path: /metrics
    spec:
      # Longer than IAMRI_GRACE_PERIOD (10s): in-flight calls get the whole drain before SIGKILL.
      terminationGracePeriodSeconds: 20
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: iamri-server
          image: iamri:0.1.0
          # The image's entrypoint listens on every interface already; said again here, where
          # the probes, ports and annotations name the same ports.
          args:
            - --listen=0.0.0.0
            - --port=50051
            - --metrics-listen=0.0.0.0
            - --metrics-port=9464
            - --store=$(IAMRI_STORE)
            - --workers=$(IAMRI_WORKERS)
            - --queue-depth=$(IAMRI_QUEUE_DEPTH)
            - --max-templates=$(IAMRI_MAX_TEMPLATES)
            - --grace-period=$(IAMRI_GRACE_PERIOD)
            - --resync-interval=$(IAMRI_RESYNC_INTERVAL)
            - --log-level=$(IAMRI_LOG_LEVEL)
          envFrom:
            - configMapRef:
                name: iamri-flags
          env:
            - name: IAMRI_STORE
              valueFrom:
                secretKeyRef:
                  name: iamri-secrets
                  key: store-uri
          ports:
            - name: grpc
              containerPort: 50051
            - name: metrics
              containerPort: 9464
          readinessProbe:
            grpc:
              port: 50051
            periodSeconds: 5
            failureThreshold: 2
          livenessProbe:
            grpc:
              port: 50051
            initialDelaySeconds: 30
            periodSeconds: 10
            failureThreshold: 3
          resources:
            requests:
              cpu: "1"
              memory: 512Mi
            limits:
              cpu: "2"
              memory: 2Gi
          securityContext:
            readOnlyRootFilesystem: true
            allowPrivilegeEscalation: false
            runAsNonRoot: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: data
              mountPath: /var/lib/iamri
      volumes:
        # The image's volume; unused with a PostgreSQL store, but writable for the SQLite default.
        - name: data
          emptyDir: {}
