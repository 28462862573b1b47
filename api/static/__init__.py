"""Static files of the dashboard (index.html, app.js, style.css), served at / and /static."""
