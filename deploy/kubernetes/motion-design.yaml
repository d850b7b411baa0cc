# The service: replicas sharing their jobs through Redis (redis.yaml, or a
# managed one: set MOTION_DESIGN_REDIS_URL), behind one Service.
# Validated in CI by .ci/kubernetes (schemas only; no cluster needed).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: motion-design
  labels:
    app.kubernetes.io/name: motion-design
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: motion-design
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxUnavailable: 0
      maxSurge: 1
  template:
    metadata:
      labels:
        app.kubernetes.io/name: motion-design
    spec:
      # Longer than the drain: running jobs finish or are handed to another replica.
      terminationGracePeriodSeconds: 40
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 65532
        runAsGroup: 65532
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: motion-design
          image: motion-design:latest
          imagePullPolicy: IfNotPresent
          args: ["serve"]
          ports:
            - name: http
              containerPort: 8080
          env:
            - name: MOTION_DESIGN_LISTEN
              value: "0.0.0.0:8080"
            - name: MOTION_DESIGN_REDIS_URL
              value: "redis://redis:6379/0"
            - name: MOTION_DESIGN_JOB_LEASE
              value: "10s"
            - name: MOTION_DESIGN_DRAIN_TIMEOUT
              value: "30s"
            - name: MOTION_DESIGN_WORKERS
              value: "2"
            # Tokens from a mounted secret: a value starting with / is a file.
            - name: MOTION_DESIGN_API_TOKEN
              value: "/var/run/secrets/motion-design/api-tokens"
          volumeMounts:
            - name: api-tokens
              mountPath: /var/run/secrets/motion-design
              readOnly: true
          readinessProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 2
          livenessProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
          resources:
            requests:
              cpu: "1"
              memory: 512Mi
            limits:
              memory: 2Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            runAsNonRoot: true
            capabilities:
              drop: ["ALL"]
      volumes:
        - name: api-tokens
          secret:
            secretName: motion-design-api-tokens
            items:
              - key: tokens
                path: api-tokens
---
apiVersion: v1
kind: Service
metadata:
  name: motion-design
  labels:
    app.kubernetes.io/name: motion-design
spec:
  selector:
    app.kubernetes.io/name: motion-design
  ports:
    - name: http
      port: 80
      targetPort: http
---
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: motion-design
spec:
  minAvailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: motion-design
