// /docs: swagger-ui from the service's own copy (api/static/vendor/swagger_ui), no CDN; the page
// obeys the service's Content-Security-Policy (no inline script). "Authorize" takes the API key.
window.ui = SwaggerUIBundle({
  url: "/openapi.json",
  dom_id: "#swagger-ui",
  deepLinking: true,
  validatorUrl: null, // the default validator badge would load from a public server
  presets: [SwaggerUIBundle.presets.apis],
  layout: "BaseLayout",
});
