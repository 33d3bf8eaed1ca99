# iamri-server flags; the Deployment passes each as --flag=$(VALUE).
apiVersion: v1
kind: ConfigMap
metadata:
  name: iamri-flags
data:
  IAMRI_WORKERS: "0"             # one per core of the pod's CPU limit
  IAMRI_QUEUE_DEPTH: "64"
  IAMRI_MAX_TEMPLATES: "1000"
  IAMRI_GRACE_PERIOD: "10s"      # the Deployment's terminationGracePeriodSeconds is longer
  IAMRI_RESYNC_INTERVAL: "30s"
  IAMRI_LOG_LEVEL: "info"
